"""`gonio analyze SESSION --map MODEL` on a session captured from the simulated rig with a
spatially varying slope (scene.texture.slope_map): the map files land in the analysis folder, the
map follows the scene's gradient, and the report (written after the map) shows it."""

from __future__ import annotations

import json

import numpy as np
import pytest
import tifffile

from gonio.cli import main


@pytest.fixture(scope="module")
def gradient_session(tmp_path_factory, capture_scene):
    out = tmp_path_factory.mktemp("map") / "session"
    return capture_scene(
        "sim-sandpaper.toml",
        out,
        [
            "scene.sensor.width=320",
            "scene.sensor.height=240",
            "scene.geometry.mm_per_px=0.3",
            'scene.texture.slope_map="gradient"',
            "scene.texture.slope_map_amplitude=0.3",
        ],
    )


def test_analyze_map_writes_the_map_into_the_analysis_folder(gradient_session, tmp_path, capsys):
    out = tmp_path / "analysis"
    rc = main(
        [
            "analyze",
            str(gradient_session),
            "--models",
            "fresnel-rough",
            "--out",
            str(out),
            "--set",
            "analysis.fixed_params.n=1.5",
            "--map",
            "corrected-bk",
            "--map-block",
            "2",
        ]
    )
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "map corrected-bk:" in text
    for name in (
        "map_slope.tif",
        "map_slope_sigma.tif",
        "map_valid.tif",
        "map_slope.png",
        "map_summary.json",
        "report.html",
    ):
        assert (out / name).is_file(), name
    summary = json.loads((out / "map_summary.json").read_text())
    assert summary["fixed_n"] == 1.5 and summary["block"] == 2
    # the scene's gradient: m0 (1 + 0.3 (2u - 1)), m0 = 0.63, so the median is m0 and columns increase
    assert summary["slope"]["median"] == pytest.approx(0.63, rel=0.02)
    slope = tifffile.imread(out / "map_slope.tif")
    cols = np.median(slope, axis=0)
    assert np.corrcoef(np.arange(cols.size), cols)[0, 1] > 0.99
    assert not np.isnan(slope).any()
    # the map was made before the report, and the report shows it
    report = json.loads((out / "report.json").read_text())
    assert report["map"]["slope"] == summary["slope"] and report["map"]["block"] == 2
    assert report["map"]["comparison"]["fit"] == "fresnel-rough"
    assert "<h2 id=roughness-map>Roughness map (corrected-bk)</h2>" in (out / "report.html").read_text()


def test_analyze_map_rejects_a_model_without_a_per_pixel_solver(gradient_session, tmp_path, capsys):
    rc = main(
        [
            "analyze",
            str(gradient_session),
            "--models",
            "vh-rough",
            "--out",
            str(tmp_path / "a"),
            "--map",
            "oren-nayar",
        ]
    )
    assert rc == 2
    assert "no per-pixel solver" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()  # refused before anything was read or written


def test_start_map_records_decodes_first_then_fits_the_same_map_in_the_background(gradient_session, tmp_path):
    """`gonio analyze --map`'s start: when start_map_records returns, every frame the map uses is
    decoded into `decoded` (the window analysis takes them from there at once); the map its future
    gives (n free: the compiled kernels, warmed on their own thread) is the one map_records makes."""
    from acquisition.reader import read_session
    from analysis.maps.session import map_records, start_map_records
    from gonio.commands.analyze import analysis_config, frame_records

    data = read_session(gradient_session)
    records = frame_records(data)
    cfg = analysis_config(data.config, [], None)
    decoded: dict = {}
    pending = start_map_records(records, cfg, "corrected-bk", 2, None, tmp_path / "bg", None, decoded)
    used = [r for r in records if r.kind == "dark" or (r.kind == "light" and r.sweep == "forward")]
    assert used and set(decoded) == {str(r.path) for r in used}
    background = pending.result(timeout=300)
    direct = map_records(records, cfg, "corrected-bk", 2, None, tmp_path / "fg")
    for name in ("slope", "slope_sigma", "n", "n_sigma", "valid"):
        assert np.array_equal(getattr(background, name), getattr(direct, name)), name
    assert background.summary["slope"] == direct.summary["slope"]
    assert sorted(background.files) == sorted(direct.files)
    for key, path in background.files.items():
        if key != "summary" and path.suffix == ".tif":
            assert np.array_equal(tifffile.imread(path), tifffile.imread(direct.files[key])), key


@pytest.mark.parametrize(
    ("error", "code", "line"),
    [
        (ValueError("a bad window"), 2, "gonio analyze: a bad window"),
        (KeyboardInterrupt(), 130, "gonio analyze: interrupted"),
    ],
)
def test_a_failed_analyze_stops_the_background_map_and_writes_no_map_file(
    gradient_session, tmp_path, capsys, monkeypatch, error, code, line
):
    """An error in the window analysis (or Ctrl-C) while the map is fitted beside it: the command
    exits with its usual code and one-line message, the map's threads have ended when it returns,
    and no map file was written (the map is stopped, not left to finish after the failure)."""
    import threading

    import analysis.pipeline

    def fail(*args, **kwargs):
        raise error

    monkeypatch.setattr(analysis.pipeline, "analyze", fail)
    out = tmp_path / "analysis"
    rc = main(
        ["analyze", str(gradient_session), "--models", "vh-rough", "--out", str(out), "--map", "corrected-bk"]
    )
    assert rc == code
    assert capsys.readouterr().err.strip().splitlines() == [line]
    assert [t.name for t in threading.enumerate() if t.name.startswith("map") and t.is_alive()] == []
    assert not list(out.glob("map_*")) and not list(out.glob("*.tif"))


def test_a_stopped_map_raises_map_stopped_within_a_strip_and_writes_nothing(gradient_session, tmp_path):
    """roughness_map's stop event, set while the strips are being fitted (from another thread, as
    `gonio analyze` does), ends the map with MapStopped before it writes any file; set before the
    call, it ends it before the fit."""
    import importlib
    import threading

    from acquisition.reader import read_session

    rm = importlib.import_module("analysis.maps.roughness_map")
    from analysis.maps.session import _fit_map, map_frames
    from analysis.maps.stop import MapStopped
    from gonio.commands.analyze import analysis_config, frame_records

    data = read_session(gradient_session)
    cfg = analysis_config(data.config, [], None)
    frames = map_frames(frame_records(data), cfg)
    stop = threading.Event()
    stop.set()
    with pytest.raises(MapStopped):
        _fit_map(frames, cfg, "corrected-bk", 1, None, tmp_path / "before", None, stop)
    assert not (tmp_path / "before").exists()
    stop = threading.Event()
    fitted: list[int] = []
    real = rm.fit_stack

    def counting(*args, **kwargs):
        if not threading.current_thread().name.startswith("map-window"):  # not the window fit beside
            fitted.append(1)
            stop.set()  # the first strip asks to stop: the later ones must not be fitted
        return real(*args, **kwargs)

    rm.fit_stack = counting
    try:
        with pytest.raises(MapStopped):
            _fit_map(frames, cfg, "corrected-bk", 1, "sync", tmp_path / "during", None, stop)
    finally:
        rm.fit_stack = real
    assert len(fitted) == 1
    assert not (tmp_path / "during").exists()


def test_a_bad_frame_ends_map_frames_at_once_and_cancels_the_queued_decodes(gradient_session, monkeypatch):
    """The first file map_frames uses fails to decode: its error comes out while the frames queued
    behind it are cancelled, not decoded (each decode here takes 50 ms; the session has 19 angles)."""
    import os
    import time

    import analysis.maps.session as session
    from acquisition.reader import read_session
    from gonio.commands.analyze import analysis_config, frame_records

    data = read_session(gradient_session)
    records = frame_records(data)
    cfg = analysis_config(data.config, [], None)
    used = [r for r in records if r.kind == "dark"]
    used += [r for r in records if r.kind == "light" and r.sweep == "forward"]
    first = str(used[0].path)
    calls: list[str] = []

    def load(record, *args):
        calls.append(str(record.path))
        if str(record.path) == first:
            raise ValueError(f"{record.path}: damaged frame")
        time.sleep(0.05)
        raise AssertionError("not reached for the frames the test counts")

    monkeypatch.setattr(session, "load_frame", load)
    with pytest.raises(ValueError, match="damaged frame"):
        session.map_frames(records, cfg)
    assert len(used) >= 15
    workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    # the bad one and those already running on the pool's workers, never the whole queue
    assert len(calls) <= min(len(used) - 1, workers + 2)


def test_a_failing_numba_warm_up_prints_nothing_and_leaves_the_error_to_the_solver(monkeypatch, capsys):
    """The kernels' warm-up thread (`gonio analyze --map` with n free) swallows a failure of their
    loading or build: no 'Exception in thread map-numba' traceback (the solver's own call reports
    it)."""
    import threading

    import analysis.maps.kernels_compiled as kernels_compiled
    from analysis.maps.session import _warm_kernels

    def broken(*args):
        raise RuntimeError("LLVM failed")

    hooked: list = []
    monkeypatch.setattr(kernels_compiled, "kernels", broken)
    monkeypatch.setattr(threading, "excepthook", hooked.append)
    t = threading.Thread(target=_warm_kernels, name="map-numba")
    t.start()
    t.join(timeout=60)
    assert hooked == [] and capsys.readouterr().err == ""

"""`gonio calibrate` and the calibration keys of `[analysis]` on bad input: one line, exit 2,
nothing recorded is overwritten."""

from __future__ import annotations

from pathlib import Path

import pytest

from gonio.cli import main

CONFIG = str(Path(__file__).resolve().parents[2] / "configs" / "sim-webcam.toml")
SMALL = [
    "--set",
    "scene.sensor.width=64",
    "--set",
    "scene.sensor.height=48",
    "--set",
    "scene.geometry.mm_per_px=1.0",
]


def test_calibrate_flat_writes_once_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "flat.npz"
    assert main(["calibrate", "flat", CONFIG, *SMALL, "--frames", "4", "--out", str(out)]) == 0
    before = out.read_bytes()
    assert "gonio calibrate flat: flat" in capsys.readouterr().out
    assert main(["calibrate", "flat", CONFIG, *SMALL, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "never overwritten" in err and len(err.strip().splitlines()) == 1
    assert out.read_bytes() == before


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--exposures", "1"], "--exposures 1"),
        (["--stops", "2", "1"], "LO < HI"),
        (["--set", 'scene.sensor.output="png16"'], "8-bit encoded"),
    ],
)
def test_calibrate_response_bad_input_exits_2(tmp_path, capsys, args, needle):
    out = tmp_path / "r.json"
    assert main(["calibrate", "response", CONFIG, *SMALL, *args, "--out", str(out)]) == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()


def test_analyze_with_a_broken_response_file_exits_2(tmp_path, capsys):
    from gonio import backends
    from gonio.config import load_config

    session = tmp_path / "s"
    cfg = load_config(
        CONFIG,
        ["scene.sensor.width=64", "scene.sensor.height=48", "scene.geometry.mm_per_px=1.0", "plan.stop=10.0"],
    )
    backends.capture_config(cfg, session)
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "goniorig-response/1", "channels": []}')
    code = main(
        ["analyze", str(session), "--set", f'analysis.response="file:{bad}"', "--out", str(tmp_path / "a")]
    )
    assert code == 2
    assert "channels must be a list" in capsys.readouterr().err
    code = main(["analyze", str(session), "--set", 'analysis.flat="flat.npz"', "--out", str(tmp_path / "a")])
    assert code == 2
    assert "analysis.flat" in capsys.readouterr().err


def test_a_response_file_of_another_camera_is_warned_about(tmp_path):
    import json

    import numpy as np

    from analysis.radiometry.response import ResponseCurve, write_response
    from gonio import backends
    from gonio.commands.analyze import analyze_session
    from gonio.config import load_config

    session = tmp_path / "s"
    cfg = load_config(
        CONFIG,
        ["scene.sensor.width=64", "scene.sensor.height=48", "scene.geometry.mm_per_px=1.0", "plan.stop=10.0"],
    )
    backends.capture_config(cfg, session)
    z = np.arange(256, dtype=float)
    g = (z / 128.0) ** 2.2
    other = ResponseCurve(
        "robertson",
        g[:, None],
        0.01 * g[:, None],
        np.full((256, 1), 100),
        (1, 254),
        [0.01, 0.02],
        {"model": "another webcam"},
    )
    write_response(tmp_path / "r.json", other)
    analyze_session(
        session, tmp_path / "a", overrides=[f'analysis.response="file:{tmp_path / "r.json"}"'], html=False
    )
    warnings = json.loads((tmp_path / "a" / "report.json").read_text())["warnings"]
    assert any("recovered on another camera" in w and "model" in w for w in warnings)


def test_a_coarse_exposure_ladder_is_warned_about(tmp_path, capsys):
    out = tmp_path / "r.json"
    assert main(["calibrate", "response", CONFIG, "--exposures", "27", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert captured.out.splitlines()[0] == str(out)
    assert "samples the levels unevenly" in captured.err
    assert main(["calibrate", "response", CONFIG, "--out", str(tmp_path / "fine.json")]) == 0
    assert "unevenly" not in capsys.readouterr().err


def test_a_saturated_flat_is_refused(tmp_path, capsys):
    out = tmp_path / "flat.npz"
    assert (
        main(["calibrate", "flat", CONFIG, *SMALL, "--set", "camera.exposure_s=0.05", "--out", str(out)]) == 2
    )
    assert "saturated" in capsys.readouterr().err and not out.exists()

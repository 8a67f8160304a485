"""`gonio demo` and `gonio analyze` on the shipped simulated scenes: the corrected-bk / V-H fits
recover the true slope within their 95 % intervals."""

from __future__ import annotations

import json

import pytest

from gonio.cli import main


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """One `gonio demo` run: (its stdout, its report.json)."""
    out_dir = tmp_path_factory.mktemp("demo") / "demo"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["demo", "--out", str(out_dir)])
    out = buf.getvalue()
    assert rc == 0, out
    (session,) = [p for p in out_dir.iterdir() if p.is_dir()]
    assert session.name.endswith("-sim-sandpaper")
    html = session / "analysis" / "report.html"
    assert f"report: {html}" in out and html.is_file()
    return out, json.loads((html.parent / "report.json").read_text())


def test_demo_sandpaper(demo):
    out, data = demo
    assert "best model (AIC): corrected-bk" in out  # the paper's proposal, an alias of fresnel-rough
    assert "ground truth 0.63" in out
    slope = data["fits"]["corrected-bk"]["params"]["slope"]
    assert slope["value"] == pytest.approx(0.63, rel=2e-3)  # the 0.2 % of the previous error bars
    assert data["ground_truth"]["model"] == "fresnel-rough"


def test_demo_truth_inside_the_interval(demo):
    """Was 0.630179 (0.630042 .. 0.630315, 2.8 sigma high): the 0 deg window sat 7 px from the
    sample's left edge and 8 px from its right, which the texture correction took as symmetric
    (issue 13). With the windows placed by the sub-pixel edges (eq. W4) and the
    saturated pixels' excess (eq. W5): 0.630013 (0.629919 .. 0.630108)."""
    out, data = demo
    assert "ground truth 0.63 (inside the interval)" in out
    slope = data["fits"]["corrected-bk"]["params"]["slope"]
    assert slope["ci95"][0] <= 0.63 <= slope["ci95"][1]


# smaller frames (same sample, coarser pixels) keep the test quick; the physics is unchanged
SMALL = ["scene.sensor.width=320", "scene.sensor.height=240"]


@pytest.mark.parametrize(
    ("config", "models", "check", "truth", "scale_px"),
    [
        # png8: was a strict xfail (mean pull +4.1 over seeds 1-10); with the 8-bit inverse on the
        # sensor's DN lattice (analysis/radiometry/assumed.py, eqs. A1-A2) -0.01 (seeds 1-10, full size)
        ("sim-wallpaper.toml", "corrected-bk,vh-rough", "corrected-bk", 0.60, 0.2),
        ("sim-very-rough.toml", "vh-series,vh-rough", "vh-series", 1.2, 0.16),
        ("sim-slightly-rough.toml", "vh-series,vh-slight", "vh-series", 0.1, 0.16),
    ],
)
def test_analyze_shipped_scenes(tmp_path, capsys, capture_scene, config, models, check, truth, scale_px):
    session = capture_scene(config, tmp_path / "s", [*SMALL, f"scene.geometry.mm_per_px={scale_px}"])
    rc = main(["analyze", str(session), "--models", models, "--out", str(tmp_path / "r")])
    out = capsys.readouterr().out
    assert rc == 0
    data = json.loads((tmp_path / "r" / "report.json").read_text())
    assert set(data["fits"]) == set(models.split(","))
    slope = data["fits"][check]["params"]["slope"]
    assert slope["ci95"] is not None and slope["ci95"][0] <= truth <= slope["ci95"][1], (slope, out)
    assert data["ground_truth"]["truth"]["slope"] == pytest.approx(truth)
    assert not data["measurements"][-1]["valid"]  # 90 deg: nothing visible, with its reason
    assert data["measurements"][-1]["reason"]


def test_analyze_bad_input_exit_codes(tmp_path, capsys, capture_scene):
    assert main(["analyze", str(tmp_path / "missing")]) == 2
    assert "not a session" in capsys.readouterr().err
    session = capture_scene(
        "sim-sandpaper.toml", tmp_path / "s", [*SMALL, "scene.geometry.mm_per_px=0.16", "plan.step=30"]
    )
    assert main(["analyze", str(session), "--models", "vh-rouhg"]) == 2
    assert "did you mean 'vh-rough'" in capsys.readouterr().err
    assert main(["analyze", str(session), "--set", "plan.step=5"]) == 2
    assert main(["analyze", str(session), "--set", "analysis.window.margin_px=-1"]) == 2
    assert "analysis.window.margin_px" in capsys.readouterr().err


def test_return_sweep_references_and_repeats_from_a_real_capture(tmp_path, capture_scene):
    from gonio.commands.analyze import analyze_session

    plan = ["plan.step=10", "plan.return_sweep=true", "plan.reference_every=3", "plan.frames_per_angle=2"]
    overrides = [*SMALL, "scene.geometry.mm_per_px=0.16", *plan]
    session = capture_scene("sim-sandpaper.toml", tmp_path / "s", overrides)
    rep = analyze_session(session, tmp_path / "r", models="corrected-bk", html=False)
    assert rep.html_path is None and rep.json_path.is_file()
    data = rep.data
    assert data["analysis"]["drift"]["kind"] == "references"
    kinds = {(v["kind"], v["sweep"]) for v in data["visits"]}
    assert {("light", "forward"), ("light", "return"), ("reference", "forward")} <= kinds
    by_angle = {m["angle_deg"]: m for m in data["measurements"]}
    assert by_angle[40.0]["visits"] == 2 and by_angle[40.0]["frames"] == 4
    slope = data["fits"]["corrected-bk"]["params"]["slope"]
    assert slope["ci95"][0] <= 0.63 <= slope["ci95"][1]


def test_terminal_intervals_carry_the_digits_that_resolve_them():
    """'95 % CI 0.63 .. 0.6303' beside 'truth 0.63 OUTSIDE' was the demo's line: 4 digits did not
    resolve a 3e-4 wide interval."""
    from gonio.commands.analyze import interval_text

    narrow = interval_text(0.630218, (0.630041, 0.630395))
    lo = float(narrow.split("[")[1].split(",")[0])
    assert lo > 0.63 and narrow == "0.630218 [0.630041, 0.630395]"
    assert interval_text(0.6305, (0.6292, 0.6317)) == "0.6305 [0.6292, 0.6317]"
    assert interval_text(0.5, None) == "0.5 [–]"


def test_analyze_hands_the_gil_on_faster_while_it_runs_and_restores_the_interval(tmp_path, monkeypatch):
    """`gonio analyze` runs with gonio.commands.analyze.SWITCH_INTERVAL_S and puts the process's
    switch interval back afterwards, also when the analysis fails."""
    import sys

    from gonio.commands import analyze as cmd

    seen = []

    def fake(*args: object, **kwargs: object) -> None:
        seen.append(sys.getswitchinterval())
        raise ValueError("no session here")

    monkeypatch.setattr(cmd, "analyze_session", fake)
    before = sys.getswitchinterval()
    assert main(["analyze", str(tmp_path)]) == 2
    assert seen == [pytest.approx(cmd.SWITCH_INTERVAL_S)] and cmd.SWITCH_INTERVAL_S < before
    assert sys.getswitchinterval() == before


def test_analyze_runs_opencv_on_one_thread_and_the_collector_less_often_and_restores_both(
    tmp_path, monkeypatch
):
    """`gonio analyze` runs with OPENCV_THREADS OpenCV threads and GC_THRESHOLD, and puts OpenCV's
    thread count and the collector's thresholds back afterwards, also when the analysis fails."""
    import gc

    import cv2

    from gonio.commands import analyze as cmd

    seen = []

    def fake(*args: object, **kwargs: object) -> None:
        seen.append((cv2.getNumThreads(), gc.get_threshold()))
        raise ValueError("no session here")

    monkeypatch.setattr(cmd, "analyze_session", fake)
    threads, thresholds = cv2.getNumThreads(), gc.get_threshold()
    cv2.setNumThreads(2)
    try:
        assert main(["analyze", str(tmp_path)]) == 2
        assert seen == [(cmd.OPENCV_THREADS, cmd.GC_THRESHOLD)]
        assert cv2.getNumThreads() == 2 and gc.get_threshold() == thresholds
    finally:
        cv2.setNumThreads(threads)


def test_the_parser_for_one_command_parses_as_the_whole_one():
    """build_parser(COMMAND) registers that sub-command only and parses its arguments as the whole
    parser does; a name that is not a sub-command's (a typo, an option, '_' for '-') gets the whole
    parser, so help and errors list every command."""
    from gonio.cli import COMMANDS, build_parser

    argv = ["analyze", "S", "--models", "lambert", "--set", "analysis.window.margin_px=4", "--map", "x"]
    assert vars(build_parser("analyze").parse_args(argv)) == vars(build_parser().parse_args(argv))
    choices = build_parser("sim-dxl")._subparsers._group_actions[0].choices
    assert list(choices) == ["sim-dxl"]
    for other in ("analyse", "--help", "sim_dxl", None):
        assert len(build_parser(other)._subparsers._group_actions[0].choices) == len(COMMANDS)

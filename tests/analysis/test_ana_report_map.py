"""The roughness map in the analysis report: `gonio analyze --map` (and `gonio demo --map`) put a
"Roughness map" section with the map PNG into report.html and a `map` object into report.json that
agrees with map_summary.json and, on a session of uniform slope, with the single-window fit."""

from __future__ import annotations

import base64
import json
import math
import re

import pytest

from gonio.cli import main

# small frames: the same 40 mm sample at 0.32 mm/px is 125 px wide
SMALL = ["scene.sensor.width=160", "scene.sensor.height=120", "scene.geometry.mm_per_px=0.32"]


@pytest.fixture(scope="module")
def uniform_session(tmp_path_factory, capture_scene):
    """The seed's sandpaper (fresnel-rough, m = 0.63, n = 1.5) with one slope everywhere."""
    return capture_scene("sim-sandpaper.toml", tmp_path_factory.mktemp("uniform") / "session", SMALL)


@pytest.fixture(scope="module")
def mapped(uniform_session, tmp_path_factory):
    """gonio analyze --map corrected-bk with n held at 1.5 (its closed-form per-pixel fit)."""
    out = tmp_path_factory.mktemp("mapped") / "analysis"
    args = [
        "analyze",
        str(uniform_session),
        "--models",
        "fresnel-rough",
        "--out",
        str(out),
        "--set",
        "analysis.fixed_params.n=1.5",
        "--map",
        "corrected-bk",
    ]
    assert main(args) == 0
    return out


def _section(html: str) -> str:
    start = html.index("<h2 id=roughness-map>")
    return html[start : html.index("<h2>", start + 5)]


def test_html_embeds_the_map_png_in_a_roughness_map_section(mapped):
    html = (mapped / "report.html").read_text()
    section = _section(html)
    assert "Roughness map (corrected-bk)" in section
    png = base64.b64encode((mapped / "map_slope.png").read_bytes()).decode("ascii")
    assert f"src='data:image/png;base64,{png}'" in section  # the very file, inline (no link)
    assert "map_slope.png" not in re.sub(r"Files:.*", "", section)  # no reference to the file
    assert "valid fraction" in section and "window fit" in section
    assert "NO</td>" not in section and "disagrees" not in section
    # the embedded picture decodes to a colour map (viridis: far from grey) with a colour bar
    import cv2
    import numpy as np

    img = cv2.imdecode(np.frombuffer(base64.b64decode(png), np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[0] > 200 and img.shape[1] > 200
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    assert np.count_nonzero(hsv[..., 1] > 100) / hsv[..., 1].size > 0.1


def test_report_json_map_agrees_with_map_summary_and_window_fit(mapped):
    data = json.loads((mapped / "report.json").read_text())
    summary = json.loads((mapped / "map_summary.json").read_text())
    m = data["map"]
    assert m["model"] == "corrected-bk" and m["fixed_n"] == 1.5
    for key in ("slope", "window_fit", "valid_fraction", "at_bound_fraction", "block", "shape", "angles_deg"):
        assert m[key] == summary[key], key
    assert m["files"]["slope_png"] == "map_slope.png"
    assert all((mapped / name).is_file() for name in m["files"].values())
    c = m["comparison"]
    assert c["reference"] == "report fit" and c["fit"] == "fresnel-rough"
    assert "n" not in c  # n held fixed: nothing to compare
    s = c["slope"]
    fit = data["fits"]["fresnel-rough"]["params"]["slope"]
    assert s["window_value"] == fit["value"] and s["window_stderr"] == fit["stderr"]
    assert s["map_median"] == summary["slope"]["median"]
    # the agreement, recomputed from the parts: within 1.96 combined standard errors
    u = math.sqrt(s["map_median_stderr"] ** 2 + fit["stderr"] ** 2 + s["systematic"] ** 2)
    assert s["uncertainty"] == pytest.approx(u)
    assert abs(summary["slope"]["median"] - fit["value"]) <= 1.96 * u
    assert s["agree"] is True
    assert summary["slope"]["median"] == pytest.approx(0.63, rel=0.005)  # and both near the truth
    assert m["valid_fraction"] > 0.99
    assert not [w for w in data["warnings"] if w.startswith("map ")]


def test_without_map_there_is_no_map_section(uniform_session, tmp_path):
    out = tmp_path / "plain"
    assert main(["analyze", str(uniform_session), "--models", "vh-rough", "--out", str(out)]) == 0
    data = json.loads((out / "report.json").read_text())
    assert data["map"] is None
    html = (out / "report.html").read_text()
    assert "Roughness map" not in html and "roughness-map" not in html
    assert not list(out.glob("map_*"))


def test_map_model_is_fitted_when_not_requested(uniform_session, tmp_path, capsys):
    """--map vh-rough with --models fresnel-rough: vh-rough joins the fits (the comparison needs
    its window fit) with an info line; the map line names the verdict."""
    out = tmp_path / "vh"
    rc = main(
        ["analyze", str(uniform_session), "--models", "fresnel-rough", "--out", str(out), "--map", "vh-rough"]
    )
    text = capsys.readouterr().out
    assert rc == 0
    data = json.loads((out / "report.json").read_text())
    assert set(data["fits"]) == {"fresnel-rough", "vh-rough"}
    assert any("vh-rough added to the fitted models" in w for w in data["warnings"])
    c = data["map"]["comparison"]
    assert c["fit"] == "vh-rough"
    assert c["slope"]["window_value"] == data["fits"]["vh-rough"]["params"]["slope"]["value"]
    assert re.search(r"map vh-rough: 125x\d+ px, valid [\d.]+ %, slope median [\d.]+", text)
    assert "n" not in data["map"] and "n_png" not in data["map"]["files"]


def test_disagreement_gives_a_warning_line_in_json_and_html():
    """map_report / map_html on plain data: a median far outside the window fit's interval."""
    from analysis.report.map_section import map_html, map_report, map_warnings

    stats = {"count": 400, "median": 0.70, "q25": 0.69, "q75": 0.71, "iqr": 0.02, "mean": 0.7, "sd": 0.015}
    summary = {
        "model": "corrected-bk",
        "block": 1,
        "shape": [20, 20],
        "angles_deg": [0.0, 30.0, 60.0],
        "valid_fraction": 0.9,
        "at_bound_fraction": 0.0,
        "slope": stats,
        "n": {**stats, "median": 1.5, "q25": 1.45, "q75": 1.55, "iqr": 0.1},
        "window_fit": {"slope": 0.7, "slope_sigma": 0.01, "valid": True, "n": 1.5, "n_sigma": 0.1},
        "fixed_n": None,
    }
    fits = {
        "fresnel-rough": {
            "model": "fresnel-rough",
            "params": {"slope": {"value": 0.63, "stderr": 0.002}, "n": {"value": 1.52, "stderr": 0.05}},
        }
    }
    m = map_report({"summary": summary, "files": {}}, fits)
    assert m["comparison"]["slope"]["agree"] is False  # 0.07 against a combined s.e. of ~0.002
    assert m["comparison"]["n"]["agree"] is True  # 0.02 against ~0.05
    (line,) = map_warnings(m)
    assert line.startswith("map corrected-bk: median slope 0.7 disagrees") and "0.63" in line
    html = map_html(m, {"summary": summary, "files": {}})
    assert "disagrees" in html and "NO</td>" in html and "yes</td>" in html
    # without the report's fit the map's own region-mean fit is the reference
    m2 = map_report({"summary": summary, "files": {}}, {})
    assert m2["comparison"]["reference"] == "map region mean" and m2["comparison"]["slope"]["agree"]
    assert map_report(None, fits) is None and map_html(None, None) == ""


def test_demo_map_shows_the_map(tmp_path, capsys):
    rc = main(
        [
            "demo",
            "--out",
            str(tmp_path / "demo"),
            *[f"--set={s}" for s in SMALL],
            "--set",
            'analysis.models=["fresnel-rough"]',
            "--map",
            "vh-rough",
            "--map-block",
            "2",
        ]
    )
    text = capsys.readouterr().out
    assert rc == 0, text
    (session,) = [p for p in (tmp_path / "demo").iterdir() if p.is_dir()]
    data = json.loads((session / "analysis" / "report.json").read_text())
    assert data["map"]["model"] == "vh-rough" and data["map"]["block"] == 2
    assert "map vh-rough:" in text
    assert "<h2 id=roughness-map>" in (session / "analysis" / "report.html").read_text()


def test_demo_rejects_a_bad_map_model_before_capturing(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "demo"), "--map", "lambert"]) == 2
    assert "no per-pixel solver" in capsys.readouterr().err
    assert not (tmp_path / "demo").exists()


def test_a_map_that_cannot_be_made_still_leaves_the_report(uniform_session, tmp_path, capsys):
    """n held outside the per-pixel solver's table: exit 2 with the reason, the report written
    with `map` holding the error and a warning line, no map files."""
    out = tmp_path / "fail"
    args = ["analyze", str(uniform_session), "--models", "vh-rough", "--out", str(out)]
    rc = main([*args, "--set", "analysis.fixed_params.n=3.5", "--map", "corrected-bk"])
    assert rc == 2
    assert "--map corrected-bk: fixed n = 3.5 lies outside" in capsys.readouterr().err
    data = json.loads((out / "report.json").read_text())
    assert data["map"]["model"] == "corrected-bk" and "outside the tabulated range" in data["map"]["error"]
    assert any(w.startswith("map corrected-bk: not made:") for w in data["warnings"])
    html = (out / "report.html").read_text()
    assert "the map could not be made" in html and "not made" in html
    assert not list(out.glob("map_*"))


def test_the_angle_plot_ahead_and_the_map_pngs_wait_for_the_one_draw_lock(tmp_path):
    """The two threads that draw with matplotlib beside other work in `gonio analyze --map` (the
    angle plot drawn ahead and the map's PNGs) draw only while they hold DRAW_LOCK: with the lock
    held elsewhere neither finishes; released, both do (the angle plot the same image as drawn
    directly)."""
    import threading
    import time

    import numpy as np

    from analysis.draw_lock import DRAW_LOCK
    from analysis.maps import output
    from analysis.report import plots

    commanded, measured = [0.0, 5.0, 10.0], [0.01, 5.02, 9.97]
    plots.angle_plot(commanded, measured)  # matplotlib imported and warm: the waits below are the lock's
    png = tmp_path / "m.png"
    values, valid = np.full((8, 8), 0.6), np.ones((8, 8), dtype=bool)
    with DRAW_LOCK:
        plots.angle_plot_ahead(commanded, measured)
        figure = output._MapFigure()
        drawer = threading.Thread(target=figure.png, args=(png, values, valid, "m", "map"), name="map-test")
        drawer.start()
        time.sleep(0.5)
        ahead = plots._AHEAD[plots._angle_key(commanded, measured)]
        assert not ahead.done() and not png.exists() and drawer.is_alive()
    drawer.join(timeout=30)
    assert png.is_file() and not drawer.is_alive()
    assert plots.angle_plot(commanded, measured) == plots._draw_angle_plot(commanded, measured)


def test_the_figures_drawn_ahead_are_the_reports_and_wait_for_the_draw_lock(uniform_session, tmp_path):
    """`gonio analyze --map` draws fig7, the residual plot and the contact sheet while the map is
    fitted (`draw_figures_ahead`): they are drawn only while the drawer holds DRAW_LOCK, the page
    that takes them is the page drawn directly, byte for byte, and a drawing that failed is drawn
    again by the page."""
    import time
    from concurrent.futures import Future

    from analysis.draw_lock import DRAW_LOCK
    from analysis.report import build_report_data
    from analysis.report import html as page
    from gonio.commands.analyze import analyze_session

    report = analyze_session(uniform_session, tmp_path / "a", models="fresnel-rough,lambert", html=False)
    result = report.result
    data = build_report_data(result)
    direct = page.render_html(data, result)
    with DRAW_LOCK:
        ahead = page.draw_figures_ahead(result)
        time.sleep(0.5)
        assert not ahead.done()
    assert page.render_html(data, result, ahead) == direct
    assert ahead.done() and ahead.result()[0] in direct
    failed: Future = Future()
    failed.set_exception(RuntimeError("drawing failed"))
    assert page.render_html(data, result, failed) == direct

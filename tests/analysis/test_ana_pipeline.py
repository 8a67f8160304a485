"""The whole analysis on synthetic sessions written as real files: windows, drift, darks, fits,
report.json (schema, no NaN) and report.html (self-contained, rendered in headless Chromium)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from analysis.config import AnalysisConfig
from analysis.models import evaluate
from analysis.outcome import AnalysisResult
from analysis.pipeline import analyze
from analysis.report import write_report

TRUTH = {"model": "vh-rough", "params": {"slope": 0.55}}


def _levels(theta):
    f = evaluate("vh-rough", theta, slope=0.55)
    return 0.5 * f / evaluate("vh-rough", 0.0, slope=0.55)


def _cfg(**kw):
    base = {"models": ["vh-rough", "lambert"], "window": {"margin_px": 3, "min_pixels": 40}}
    base.update(kw)
    return AnalysisConfig.model_validate(base)


def _strict_json(path: Path):
    def reject(token):
        raise AssertionError(f"{token} in report.json")

    return json.loads(path.read_text(), parse_constant=reject)


@pytest.fixture(scope="module")
def full_report(tmp_path_factory, synth):
    """One synthetic session analysed with report.html (shared by the schema and render tests)."""
    tmp = tmp_path_factory.mktemp("full")
    recs = synth.make_session(tmp / "s", _levels, frames_per_angle=2, dark=2, seed=1)
    result = analyze(recs, _cfg(), {"id": "synthetic-1", "frames": recs}, TRUTH)
    assert isinstance(result, AnalysisResult) and not (tmp / "out").exists()  # analyze writes nothing
    return write_report(result, tmp / "out")


def test_pipeline_report_schema_and_recovery(full_report):
    rep = full_report
    data = _strict_json(rep.json_path)
    assert set(data) >= {"session", "measurements", "fits", "best_model", "warnings", "ground_truth"}
    assert data["session"]["id"] == "synthetic-1"
    ms = data["measurements"]
    assert [m["angle_deg"] for m in ms] == list(np.arange(0.0, 91.0, 5.0))
    for m in ms:
        assert set(m) >= {
            "angle_deg",
            "radiance",
            "normalized",
            "stderr",
            "pixels",
            "frames",
            "valid",
            "reason",
        }
        assert m["frames"] == 2
        assert (m["reason"] == "") == m["valid"]
    assert not ms[-1]["valid"] and "no sample pixels" in ms[-1]["reason"]
    assert ms[0]["normalized"] == 1.0
    fit = data["fits"]["vh-rough"]
    assert set(fit) >= {"params", "rmse", "aic", "bic", "converged", "warnings", "seconds"}
    slope = fit["params"]["slope"]
    assert set(slope) >= {"value", "stderr", "ci95"}
    assert slope["ci95"][0] <= 0.55 <= slope["ci95"][1]
    assert data["best_model"] == "vh-rough"
    assert data["ground_truth"]["comparison"]["vh-rough"]["slope"]["within_ci95"] is True
    assert any("dark frame" in w for w in data["warnings"])
    assert any("left out of the fits" in w and "90 deg" in w for w in data["warnings"])
    html = rep.html_path.read_text()
    assert html.count("data:image/png;base64,") >= 4
    assert "http://" not in html and "https://" not in html and "<script" not in html


def test_return_sweep_drift_is_corrected(tmp_path, synth):
    recs = synth.make_session(tmp_path / "s", _levels, return_sweep=True, drift_per_s=-0.004, seed=2)
    on = analyze(recs, _cfg(), {"id": "d"}, TRUTH)
    off = analyze(recs, _cfg(drift="none"), {"id": "d"}, TRUTH)
    assert any("drift corrected" in w for w in on.warnings)
    # a 15 % drop over the sweep biases the uncorrected combination; corrected, the fit finds the truth
    s_on, s_off = on.fits["vh-rough"].params["slope"], off.fits["vh-rough"].params["slope"]
    assert s_on.ci95[0] <= 0.55 <= s_on.ci95[1]
    assert (
        abs(s_on.value - 0.55) < abs(s_off.value - 0.55)
        or off.fits["vh-rough"].chi2 > on.fits["vh-rough"].chi2
    )


def test_clipped_reference_is_invalid_and_normalisation_falls_back(tmp_path, synth):
    def bright(theta):
        return 2.0 * _levels(theta)  # 0 deg at full scale and beyond: clipped

    recs = synth.make_session(tmp_path / "s", bright, seed=3)
    rep = write_report(analyze(recs, _cfg(), {"id": "clip"}, TRUTH), tmp_path / "out", html=False)
    m0 = rep.measurements[0]
    assert not m0.valid and m0.reason.startswith("clipped")
    assert any("normalised by" in w for w in rep.warnings)
    data = _strict_json(rep.json_path)
    assert data["measurements"][0]["valid"] is False


def test_srgb8_and_dng_sessions(tmp_path, synth):
    for fmt in ("srgb8", "dng"):
        recs = synth.make_session(tmp_path / fmt, _levels, fmt=fmt, seed=4, noise=0.002)
        rep = analyze(recs, _cfg(), {"id": fmt}, TRUTH)
        p = rep.fits["vh-rough"].params["slope"]
        assert abs(p.value - 0.55) < 0.03, fmt
        assert all(np.isfinite([m.normalized, m.stderr]).all() for m in rep.measurements)


def test_fixed_window_mode(tmp_path, synth):
    recs = synth.make_session(tmp_path / "s", _levels, seed=5)
    cfg = _cfg(window={"mode": "fixed", "fixed": [20, 25, 120, 70], "min_pixels": 40})
    rep = analyze(recs, cfg, {"id": "fixed"}, TRUTH)
    assert {m.window_source for m in rep.measurements[:-1]} == {"fixed"}
    p = rep.fits["vh-rough"].params["slope"]
    assert p.ci95[0] <= 0.55 <= p.ci95[1]


def test_no_light_frames_is_an_input_error():
    with pytest.raises(ValueError, match="no light frames"):
        analyze([], _cfg(), {}, None)


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(
    CHROMIUM is None,
    reason="Chromium is not installed (apt-get install chromium): report.html is not rendered in a browser",
)
def test_report_html_renders_in_headless_chromium(tmp_path, full_report):
    rep = full_report
    shot = tmp_path / "shot.png"
    cmd = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--no-first-run",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp_path / 'profile'}",
        f"--screenshot={shot}",
        "--window-size=1100,2400",
        rep.html_path.resolve().as_uri(),
    ]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    import cv2

    img = cv2.imread(str(shot), cv2.IMREAD_GRAYSCALE)
    assert img is not None and img.shape == (2400, 1100)
    dark = np.count_nonzero(img < 200) / img.size
    assert dark > 0.02, f"page looks blank ({100 * dark:.2f} % non-white pixels)"
    assert img.std() > 20

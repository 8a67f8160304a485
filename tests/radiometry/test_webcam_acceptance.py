"""Acceptance on the simulated webcam (configs/sim-webcam.toml: 8-bit, logarithmic tone curve,
20 % vignetting): calibrations recovered with `gonio calibrate`, sessions captured and analysed
through the CLI's Python API.

Tolerances fixed in advance (and where they come from):
- uncalibrated (sRGB assumed, no flat): the slope misses the truth by more than 3 standard errors
  of the calibrated fit, and the model is rejected (reduced chi^2 p < 1e-3);
- calibrated: truth inside the 95 % interval; interval width within [0.5, 2] x that of a linear
  camera. The linear camera is the same scene and sensor (12-bit ADC, same noise) with
  vignetting-free optics and a linear 16-bit file: the ideal the calibrations aim at. Not an
  8-bit linear camera: its 1/255 steps hold the dark angles in a handful of codes (65 deg at code
  ~8, no dithering left at 70 deg), so its slope interval is 13x the 16-bit one (0.0083 against
  0.00063 on seed 5, reduced chi^2 145): the tone curve of the webcam is what keeps those angles,
  and comparing with a worse camera would hide a calibration that throws information away. The
  range was set after seeing one run on seed 3 (ratio 1.52); these tests run on seed 5;
- response: over codes 15..250 (signal above ~30 read-noise sigma) the fraction of codes within
  1.96 u lies inside the two-sided exact binomial 99 % band for p = 0.95 (too wide fails as too
  narrow does); seed 11, not seed 3 that chose the factor of eq. R2. The true curve is the exact
  inverse of the simulated camera (sim.sensor.code_means: the mean linear signal of the 12-bit
  DNs that give each code), not the tone curve at the code's centre: a code holds 2 or 3 DNs at
  the dark end, and what a window mean averages is their mean;
- HDR: angles invalid (saturated or black) with one exposure are valid with the bracket; the
  bracketed session records bracketed dark frames (the dark current is 6 % of the signal at
  75 deg, where the merge has a 0.1 % standard error), and the merged slope's 95 % interval
  holds the truth;
- white reference: the simulated reflectance factor at 0 deg (the albedo: texture mean 1) inside
  the 95 % interval.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binom, chi2

from gonio import backends
from gonio.commands.analyze import analyze_session
from gonio.commands.calibrate import calibrate_flat, calibrate_response
from gonio.config import load_config
from sim.sensor import code_means

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "sim-webcam.toml"
SEED = ["scene.seed=5"]
TRUTH = 0.63


@pytest.fixture(scope="module")
def cal(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("webcam")
    resp = root / "response.json"
    calibrate_response(load_config(CONFIG, SEED), resp)
    flat = root / "flat.npz"
    calibrate_flat(load_config(CONFIG, [*SEED, f'analysis.response="file:{resp}"']), flat)
    return {"root": root, "response": resp, "flat": flat}


def _session(root: Path, name: str, overrides: list[str]) -> Path:
    out = root / name
    if not out.exists():
        res = backends.capture_config(load_config(CONFIG, [*SEED, *overrides]), out)
        assert res.status == "complete", res.reason
    return out


def _calibrated(cal: dict[str, Path]) -> list[str]:
    return [f'analysis.response="file:{cal["response"]}"', f'analysis.flat="file:{cal["flat"]}"']


def _slope(report: object) -> tuple[float, float, tuple[float, float]]:
    p = report.fits["fresnel-rough"].params["slope"]
    return p.value, p.stderr, tuple(p.ci95)


def test_uncalibrated_the_slope_misses_the_truth(cal):
    s = _session(cal["root"], "webcam", [])
    raw = analyze_session(s, cal["root"] / "a-raw", html=False)
    good = analyze_session(s, cal["root"] / "a-cal", overrides=_calibrated(cal), html=False)
    m_raw, _, _ = _slope(raw)
    m_cal, se_cal, _ = _slope(good)
    assert abs(m_raw - TRUTH) > 3 * se_cal
    fit = raw.data["fits"]["fresnel-rough"]
    assert chi2.sf(fit["chi2"], fit["dof"]) < 1e-3


def test_calibrated_the_truth_is_inside_an_interval_as_wide_as_a_linear_cameras(cal):
    s = _session(cal["root"], "webcam", [])
    good = analyze_session(s, cal["root"] / "a-cal2", overrides=_calibrated(cal), html=False)
    _, _, ci = _slope(good)
    assert ci[0] <= TRUTH <= ci[1]
    lin = _session(
        cal["root"],
        "linear",
        ['scene.sensor.output="png16"', 'scene.sensor.response="linear"', "scene.sensor.vignetting=0.0"],
    )
    ref = analyze_session(lin, cal["root"] / "a-lin", overrides=['analysis.response="linear"'], html=False)
    _, _, ci_lin = _slope(ref)
    assert ci_lin[0] <= TRUTH <= ci_lin[1]
    ratio = (ci[1] - ci[0]) / (ci_lin[1] - ci_lin[0])
    assert 0.5 <= ratio <= 2.0, ratio


def test_the_report_records_the_calibration_files(cal):
    s = _session(cal["root"], "webcam", [])
    out = cal["root"] / "a-html"
    analyze_session(s, out, overrides=_calibrated(cal))
    data = json.loads((out / "report.json").read_text())
    r = data["radiometry"]
    from analysis.radiometry.files import sha256_of

    assert r["response"]["path"] == str(cal["response"]) and r["response"]["sha256"] == sha256_of(
        cal["response"]
    )
    assert r["flat"]["sha256"] == sha256_of(cal["flat"])
    factors = [c["factor"] for c in r["flat"]["correction"] if c["factor"] is not None]
    assert 0.85 < min(factors) < max(factors) < 1.0  # vignetting: the window loses up to 15 %
    assert not any("another camera" in w for w in data["warnings"])
    html = (out / "report.html").read_text()
    assert "<h2>Radiometry</h2>" in html and "response curve" in html and "flat field" in html


def test_the_recovered_response_matches_the_true_curve_within_its_uncertainty(tmp_path):
    cfg = load_config(CONFIG, ["scene.seed=11"])
    calibrate_response(cfg, tmp_path / "r.json")
    doc = json.loads((tmp_path / "r.json").read_text())
    sensor = cfg.scene.sensor
    truth = code_means(sensor.response, sensor.bit_depth, sensor.black_level)
    truth = truth / truth[doc["norm_code"]]
    g = np.asarray(doc["channels"][0]["linear"])
    u = np.asarray(doc["channels"][0]["uncertainty"])
    codes = np.arange(15, 251)
    codes = codes[u[codes] > 0]  # the normalisation code has u = 0 by construction
    inside = int(np.sum(np.abs(g[codes] - truth[codes]) <= 1.96 * u[codes]))
    n = codes.size
    lo, hi = binom.ppf(0.005, n, 0.95), binom.ppf(0.995, n, 0.95)
    assert lo <= inside <= hi, (inside, n, lo, hi)
    assert doc["coverage"] >= 0.5 and doc["camera"]["model"] == "goniorig simulated camera"


@pytest.fixture(scope="module")
def hdr_pair(cal):
    """One exposure at 3x (0 deg saturates, grazing angles black) and a 5-stop bracket with its
    bracketed dark frames, analysed."""
    over = ["camera.exposure_s=0.03"]
    single = _session(cal["root"], "single", over)
    hdr = _session(cal["root"], "hdr", [*over, "plan.bracket={stops=[-2,0,2,4,6]}", "plan.dark_frames=2"])
    a = analyze_session(single, cal["root"] / "a-single", overrides=_calibrated(cal), html=False)
    b = analyze_session(hdr, cal["root"] / "a-hdr", overrides=_calibrated(cal), html=False)
    return a, b


def test_an_hdr_bracket_recovers_angles_one_exposure_loses(hdr_pair):
    a, b = hdr_pair
    lost = {m.angle_deg for m in a.measurements if not m.valid}
    kept = {m.angle_deg for m in b.measurements if m.valid}
    reasons = " ".join(m.reason for m in a.measurements if not m.valid)
    assert "saturated" in reasons and "sensor floor" in reasons
    recovered = lost & kept
    assert 0.0 in recovered and 75.0 in recovered and len(recovered) >= 8
    assert b.data["radiometry"]["hdr"]["exposures_per_visit"] == 5


def test_the_hdr_merged_slope_holds_the_truth(hdr_pair):
    _, _, ci = _slope(hdr_pair[1])
    assert ci[0] <= TRUTH <= ci[1]


def test_the_white_reference_gives_the_absolute_reflectance(cal):
    s = _session(cal["root"], "webcam", [])
    rep = analyze_session(s, cal["root"] / "a-white", overrides=_calibrated(cal), html=False)
    w = rep.data["radiometry"]["white_reference"]
    at0 = w["at_reference_angle"]
    assert at0["angle_deg"] == 0.0
    albedo = 0.5
    assert at0["ci95"][0] <= albedo <= at0["ci95"][1]
    assert 0.001 < at0["stderr"] / at0["reflectance_factor"] < 0.02
    assert at0["brdf_sr"] == pytest.approx(at0["reflectance_factor"] / math.pi)
    assert w["reflectance"] == 0.99 and w["angle_deg"] == pytest.approx(60.0, abs=0.1)


DRIFT_PER_MIN = -0.02  # the simulated lamp: 2 % dimmer per minute of session clock


@pytest.fixture(scope="module")
def drifting(cal):
    """A session under a drifting lamp (settle 10 s: about 200 s long, 6 % drift) with white visits
    before and after the sweep, analysed with and without the white standard's drift correction."""
    s = _session(
        cal["root"],
        "drifting",
        [
            f"scene.light.drift_per_min={DRIFT_PER_MIN}",
            "plan.settle_s=10.0",
            "plan.white_reference={angle_deg=60.0, frames=2, before=true}",
        ],
    )
    out = {}
    for mode in ("interpolate", "none"):
        over = [*_calibrated(cal), f'analysis.white_reference.drift="{mode}"']
        out[mode] = analyze_session(s, cal["root"] / f"a-drift-{mode}", overrides=over, html=False)
    return out


def test_the_white_reference_follows_a_drifting_lamp(drifting):
    w = drifting["interpolate"].data["radiometry"]["white_reference"]
    at0 = w["at_reference_angle"]
    assert at0["ci95"][0] <= 0.5 <= at0["ci95"][1]  # corrected: the albedo inside the interval
    lamp = w["drift"]
    t1, t2 = w["visit_levels"][0]["t_s"], w["visit_levels"][-1]["t_s"]
    f = lambda t: 1.0 + DRIFT_PER_MIN * t / 60.0  # noqa: E731  (the simulator's lamp)
    expected = (f(t2) / f(t1) - 1.0) / ((t2 - t1) / 60.0)
    assert abs(lamp["per_minute"] - expected) <= 2.576 * lamp["per_minute_stderr"]
    assert lamp["corrected"] and w["visits"] == 2


def test_without_the_drift_correction_the_white_reference_misses(drifting):
    w = drifting["none"].data["radiometry"]["white_reference"]
    at0 = w["at_reference_angle"]
    assert not at0["ci95"][0] <= 0.5 <= at0["ci95"][1]
    assert w["drift"]["corrected"] is False


def test_the_response_uncertainty_reaches_the_slope(cal):
    s = _session(cal["root"], "webcam", [])
    rep = analyze_session(s, cal["root"] / "a-prop", overrides=_calibrated(cal), html=False)
    prop = rep.data["radiometry"]["response"]["propagation"]
    u = prop["fits"]["fresnel-rough"]["slope"]
    assert prop["members"] == 8 and u > 0
    rels = [a["rel_stderr"] for a in prop["angles"] if a["rel_stderr"] is not None]
    assert rels[0] == 0.0 and max(rels) > 0  # the reference angle carries none: it is divided out
    # the same analysis with the subset curves taken out of the file: no response term
    doc = json.loads(cal["response"].read_text())
    for ch in doc["channels"]:
        ch.pop("members")
    bare = cal["root"] / "bare-response.json"
    if not bare.exists():
        bare.write_text(json.dumps(doc))
    over = [f'analysis.response="file:{bare}"', _calibrated(cal)[1]]  # the same flat field
    plain = analyze_session(s, cal["root"] / "a-bare", overrides=over, html=False)
    se_plain = plain.fits["fresnel-rough"].params["slope"].stderr
    se = rep.fits["fresnel-rough"].params["slope"].stderr
    assert se == pytest.approx(math.hypot(se_plain, u), rel=1e-6)
    assert plain.data["radiometry"]["response"]["propagation"] is None
    assert any("keeps no subset curves" in w for w in plain.data["warnings"])


def test_the_hdr_bracket_narrows_the_interval(cal, hdr_pair):
    """How a lab gets the width back: the bracket reaches the grazing angles (to 75 deg) and holds
    every angle in codes where the response is best known; its interval (response error included)
    is narrower than one calibrated exposure per angle gives."""
    s = _session(cal["root"], "webcam", [])
    one = analyze_session(s, cal["root"] / "a-one", overrides=_calibrated(cal), html=False)
    _, _, ci_one = _slope(one)
    _, _, ci_hdr = _slope(hdr_pair[1])
    assert ci_hdr[1] - ci_hdr[0] < ci_one[1] - ci_one[0]

"""The per-pixel map is not biased by low-signal angles (issue 6, measured bias of the n-free
corrected-bk map): on simulated sessions of uniform slope the map median agrees with the truth and
with the report's single-window fit; angles whose registered signal is below k x noise are left
out with a recorded reason; the noise model is estimated from the data."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from analysis.maps import roughness_map
from gonio.cli import main

SMALL = ["scene.sensor.width=160", "scene.sensor.height=120", "scene.geometry.mm_per_px=0.32"]


def _analyze(session: Path, out: Path, fit: str, model: str) -> tuple[dict, dict]:
    assert main(["analyze", str(session), "--models", fit, "--out", str(out), "--map", model]) == 0
    report = json.loads((out / "report.json").read_text())
    summary = json.loads((out / "map_summary.json").read_text(), parse_constant=pytest.fail)
    return report, summary


@pytest.fixture(scope="module", params=[1, 2])
def sandpaper(request, tmp_path_factory, capture_scene):
    """The seed's sandpaper (fresnel-rough, m = 0.63, n = 1.5), n free in the map."""
    root = tmp_path_factory.mktemp(f"sandpaper{request.param}")
    session = capture_scene("sim-sandpaper.toml", root / "session", [*SMALL, f"scene.seed={request.param}"])
    return _analyze(session, root / "analysis", "fresnel-rough", "corrected-bk")


def test_n_free_corrected_bk_map_agrees_with_truth_and_window_fit(sandpaper):
    report, summary = sandpaper
    comp = report["map"]["comparison"]
    assert comp["reference"] == "report fit" and comp["fit"] == "fresnel-rough"
    s, n = comp["slope"], comp["n"]
    assert s["agree"] is True and n["agree"] is True
    assert not [w for w in report["warnings"] if w.startswith("map ")]
    # the truth within the comparison's combined uncertainty once the simulated estimator bias is
    # taken out (map median, window fit, Monte-Carlo error of the bias)
    assert abs(s["map_median"] - s["estimator_bias"] - 0.63) <= 1.96 * s["uncertainty"]
    assert abs(n["map_median"] - n["estimator_bias"] - 1.5) <= 1.96 * n["uncertainty"]
    # before the fix: median 0.641-0.649 and n 1.87 on every such run
    assert s["map_median"] == pytest.approx(0.63, rel=0.006)
    assert n["map_median"] == pytest.approx(1.5, abs=0.08)
    assert summary["valid_fraction"] > 0.99
    # the map's own region-mean fit (summary window_fit) no longer selects positive pixels
    assert summary["window_fit"]["slope"] == pytest.approx(0.63, rel=0.01)
    # what is left of the gap is the n-free per-pixel estimator's own (simulated in the summary)
    bias = summary["estimator_bias"]
    assert -0.01 < bias["slope_rel"] < 0.0
    gap = summary["slope"]["median"] - summary["window_fit"]["slope"]
    assert gap == pytest.approx(bias["slope"], abs=0.0015)


def test_grazing_angles_of_the_sandpaper_are_cut_with_a_reason(sandpaper):
    _, summary = sandpaper
    cut = {round(c["angle_deg"]): c for c in summary["angles_cut"]}
    # ~1 e- of signal against ~3 e- of read noise at 75-85 deg; 90 deg is edge-on
    assert {75, 80, 85, 90} <= set(cut)
    for a in (75, 80, 85):
        assert cut[a]["snr"] < summary["snr_min"]
        assert "below" in cut[a]["reason"] and "noise" in cut[a]["reason"]
    assert "edge-on" in cut[90]["reason"] and cut[90]["snr"] is None
    fitted = [round(a) for a in summary["angles_deg"]]
    assert fitted == list(range(0, 75, 5))  # 70 deg (~80 e-) is kept
    snr = {round(r["angle_deg"]): r for r in summary["angle_snr"]}
    assert all(snr[a]["fitted"] == (a in fitted) for a in snr)
    # the floor comes from the data: ~3 e- read noise + 1 DN quantisation at 5 e-/DN, about
    # 0.5 DN = 0.012 in the frames' unit (full scale / s at 0.01 s); the gain term is the shot noise
    noise = summary["noise_model"]
    assert 0.005 < noise["floor_sd"] < 0.03
    assert noise["gain"] > 0


@pytest.fixture(scope="module")
def vh_scene(tmp_path_factory, capture_scene):
    root = tmp_path_factory.mktemp("vh")
    overrides = ["scene.seed=4", 'scene.material.model="vh-rough"', "scene.material.params={slope=0.45}"]
    session = capture_scene("sim-sandpaper.toml", root / "session", [*SMALL, *overrides])
    return _analyze(session, root / "analysis", "vh-rough", "vh-rough")


def test_vh_rough_map_agrees_with_truth_and_window_fit(vh_scene):
    report, summary = vh_scene
    s = report["map"]["comparison"]["slope"]
    assert s["agree"] is True
    assert abs(s["map_median"] - 0.45) <= 1.96 * s["uncertainty"]
    assert s["map_median"] == pytest.approx(0.45, rel=0.003)
    assert summary["angles_cut"] and all(c["reason"] for c in summary["angles_cut"])
    assert abs(summary["estimator_bias"]["slope_rel"]) < 1e-3  # closed form: no n to soak up noise


# --- plain data: the cut and the noise model on a registered stack with a known floor ---------------

ANGLES = np.arange(0.0, 90.0, 5.0)


def _stack(
    rng: np.random.Generator,
    floor_sd: float,
    peak_e: float,
    shape: tuple[int, int] = (60, 80),
    model: str = "vh-rough",
    params: dict | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """MODEL (default vh-rough, m = 0.5) in electrons with Poisson shot noise and Gaussian read noise."""
    from analysis.models import evaluate

    rel = np.asarray(evaluate(model, ANGLES, **(params or {"slope": 0.5})), dtype=float)
    lam = peak_e * rel / rel[0]
    out = rng.poisson(lam[:, None, None] * np.ones((1, *shape))).astype(np.float64)
    out += rng.normal(0.0, floor_sd, out.shape)
    return out.astype(np.float32), lam


def test_low_signal_angles_are_left_out_with_reason_and_floor_from_data(tmp_path):
    rng = np.random.default_rng(5)
    floor = 4.0
    stack, lam = _stack(rng, floor, 5000.0)
    res = roughness_map(list(zip(ANGLES, stack, strict=True)), "vh-rough", registered=True, out_dir=tmp_path)
    summary = json.loads((tmp_path / "map_summary.json").read_text(), parse_constant=pytest.fail)
    snr_true = lam / np.sqrt(floor**2 + lam)
    cut = {round(c["angle_deg"]) for c in summary["angles_cut"]}
    k = summary["snr_min"]
    clear_out = {round(a) for a, s in zip(ANGLES, snr_true, strict=True) if s < 0.5 * k}
    clear_in = {round(a) for a, s in zip(ANGLES, snr_true, strict=True) if s > 2.0 * k}
    assert clear_out and clear_out <= cut and not (clear_in & cut)
    assert sorted(cut | {round(a) for a in summary["angles_deg"]}) == [round(a) for a in ANGLES]
    assert all("below" in c["reason"] for c in summary["angles_cut"])
    # the estimated noise model: floor (read noise) and gain (1 for electrons)
    noise = summary["noise_model"]
    assert noise["floor_sd"] == pytest.approx(floor, rel=0.15)
    assert noise["gain"] == pytest.approx(1.0, rel=0.15)
    # unbiased: the median slope at the truth within a few of its standard errors
    m = res.slope[res.valid]
    se = 1.2533 * m.std() / math.sqrt(m.size)
    assert abs(np.median(m) - 0.5) < max(5 * se, 1e-3)
    assert summary["window_fit"]["slope"] == pytest.approx(0.5, rel=2e-3)


def test_old_weighting_is_biased_on_the_same_stack():
    """The previous weights (w = I, non-positive entries dropped, every angle kept) on the same
    data read n and the slope high, n free: the bias this module removes (guards against a vacuous
    test). Sandpaper-like levels: 12000 e- at 0 deg, 3 e- read noise, m = 0.63, n = 1.5."""
    from analysis.maps.design import build_design
    from analysis.maps.roughness_map import fit_stack

    rng = np.random.default_rng(6)
    truth = {"slope": 0.63, "n": 1.5}
    stack, _ = _stack(rng, 3.0, 12000.0, (40, 60), "fresnel-rough", truth)
    d = build_design("corrected-bk", ANGLES)
    old = fit_stack(stack.astype(np.float64), d)
    ok = old[4] > 0.5
    assert np.median(old[2][ok]) > 1.7 and np.median(old[0][ok]) > 0.63 * 1.01
    new = roughness_map(list(zip(ANGLES, stack, strict=True)), "corrected-bk", registered=True)
    assert np.median(new.slope[new.valid]) == pytest.approx(0.63, rel=0.006)
    assert np.median(new.n[new.valid]) == pytest.approx(1.5, abs=0.08)


def test_too_few_angles_above_the_noise_is_a_clear_error():
    rng = np.random.default_rng(7)
    stack, _ = _stack(rng, 4.0, 5000.0)
    with pytest.raises(ValueError, match="angles have a registered mean signal"):
        roughness_map(list(zip(ANGLES, stack, strict=True)), "vh-rough", registered=True, snr_min=1e4)

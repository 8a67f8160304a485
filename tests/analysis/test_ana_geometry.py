"""Every geometry the simulator renders is fitted as what it is: simulated sessions of co-located,
bistatic (camera at 22.5 and 45 deg from the light) and camera-on-normal rigs, with fresnel-rough
and vh-rough truths, recover the true slope inside the 95 % interval.

Interval widths (bounds fixed before any run: between 1/3 and 3 times the reference): every
geometry's width against the width its own information predicts (the same fit on the noiseless
truth at the session's measurement angles with the session's standard errors, stderr taken as
true), and the bistatic widths against the co-located session's. The camera on the normal is not
compared with co-located: its tilt is tan(theta/2) (0..0.92 over 0..85 deg) instead of tan(theta)
(0..11), so the slope is intrinsically less determined (measured: 3.6-6 times wider)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from analysis.fitting import fit_model
from analysis.models import evaluate
from gonio.commands.analyze import analyze_session

# small frames (coarse pixels on the 40 mm sample) keep each capture quick
SMALL = ["scene.sensor.width=160", "scene.sensor.height=120", "scene.geometry.mm_per_px=0.4"]
GEOMETRIES = {
    "colocated": ['geometry.rig="colocated"'],
    "bistatic-22.5": ['geometry.rig="bistatic"', "geometry.camera_angle_deg=22.5"],
    "bistatic-45": ['geometry.rig="bistatic"', "geometry.camera_angle_deg=45.0"],
    "normal": ['geometry.rig="normal"'],
}
TRUTHS = {
    "fresnel-rough": (["scene.material.params={slope = 0.63, n = 1.5}"], "corrected-bk", 0.63),
    "vh-rough": (
        ['scene.material.model="vh-rough"', "scene.material.params={slope = 0.45}"],
        "vh-rough",
        0.45,
    ),
}
TRUE_PARAMS = {"fresnel-rough": {"slope": 0.63, "n": 1.5}, "vh-rough": {"slope": 0.45}}
WIDTH_RATIO = (1.0 / 3.0, 3.0)


def _expected_width(data: dict, truth: str) -> float:
    """95 % width of the slope from the noiseless truth at the session's valid measurements."""
    ms = [m for m in data["measurements"] if m["valid"]]
    ti, tr, phi = (np.array([m[k] for m in ms]) for k in ("theta_i_deg", "theta_r_deg", "phi_r_deg"))
    y = evaluate(truth, ti, tr, phi, **TRUE_PARAMS[truth])
    fit = fit_model(
        TRUTHS[truth][1], y / y[0], [m["stderr"] for m in ms], ti, tr, phi, covariance_mode="unscaled"
    )
    lo, hi = fit.params["slope"].ci95
    return hi - lo


def _slope(capture_scene, tmp: Path, truth: str, geometry: str) -> tuple[dict, dict]:
    overrides, model, _ = TRUTHS[truth]
    session = capture_scene(
        "sim-sandpaper.toml", tmp / f"{truth}-{geometry}", [*SMALL, *overrides, *GEOMETRIES[geometry]]
    )
    analyze_session(session, tmp / f"r-{truth}-{geometry}", models=model, html=False)
    data = json.loads((tmp / f"r-{truth}-{geometry}" / "report.json").read_text())
    return data, data["fits"][model]["params"]["slope"]


@pytest.fixture(scope="module")
def colocated_width(tmp_path_factory, capture_scene) -> dict[str, float]:
    tmp = tmp_path_factory.mktemp("colocated")
    out = {}
    for truth in TRUTHS:
        _, p = _slope(capture_scene, tmp, truth, "colocated")
        out[truth] = p["ci95"][1] - p["ci95"][0]
    return out


@pytest.mark.parametrize("truth", list(TRUTHS))
@pytest.mark.parametrize("geometry", list(GEOMETRIES))
def test_geometry_recovers_the_truth(tmp_path, capture_scene, colocated_width, truth, geometry):
    data, p = _slope(capture_scene, tmp_path, truth, geometry)
    true_slope = TRUTHS[truth][2]
    assert p["ci95"] is not None and p["ci95"][0] <= true_slope <= p["ci95"][1], (geometry, p)
    width = p["ci95"][1] - p["ci95"][0]
    ratio = width / _expected_width(data, truth)
    assert WIDTH_RATIO[0] <= ratio <= WIDTH_RATIO[1], ratio
    if geometry.startswith("bistatic"):
        ratio = width / colocated_width[truth]
        assert WIDTH_RATIO[0] <= ratio <= WIDTH_RATIO[1], ratio
    geo = data["analysis"]["geometry"]
    assert geo["rig"] == GEOMETRIES[geometry][0].split("=")[1].strip('"')
    for m in data["measurements"]:
        assert {"theta_i_deg", "theta_r_deg", "phi_r_deg"} <= set(m)
    if geometry == "normal":
        assert all(m["theta_r_deg"] == 0.0 for m in data["measurements"])
    if geometry.startswith("bistatic"):
        alpha = float(GEOMETRIES[geometry][1].split("=")[1])
        for m in data["measurements"]:
            assert m["theta_r_deg"] == pytest.approx(abs(m["measured_deg"] - alpha), abs=1e-9)

"""`gonio analyze --map` maps a session in the geometry it was captured in: simulated bistatic
(camera 22.5 deg from the light) and camera-on-normal sessions, fresnel-rough and vh-rough truths.

For each: the map median recovers the true slope (|median - truth - b| <= 3.5 u, b the map's
simulated estimator bias and u = sqrt(se^2 + se_b^2), se from the spread of the block medians and
se_b the Monte-Carlo error of b: the terms of the report's comparison with the window fit, less the
window's own error; settled on seeds 21-23, where se alone gave |z| up to 5.5, and run here on
seeds 31-32), the comparison with the window fit of
the same session (which uses the same `measurement_angles`) agrees within the tolerance the
report derives from the estimators' variances (|z| <= 3.5), the summary states the geometry, and
the same frames mapped as if co-located miss the truth (so the test could fail)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from analysis.report.map_section import median_stderr
from gonio.commands.analyze import analyze_session

SMALL = ["scene.sensor.width=160", "scene.sensor.height=120", "scene.geometry.mm_per_px=0.32"]
GEOMETRIES = {
    "bistatic-22.5": ['geometry.rig="bistatic"', "geometry.camera_angle_deg=22.5"],
    "normal": ['geometry.rig="normal"'],
}
TRUTHS = {
    "fresnel-rough": (
        ["scene.material.params={slope = 0.63, n = 1.5}"],
        "fresnel-rough",
        "corrected-bk",
        0.63,
    ),
    "vh-rough": (
        ['scene.material.model="vh-rough"', "scene.material.params={slope = 0.6}"],
        "vh-rough",
        "vh-rough",
        0.6,
    ),
}
Z_MAX = 3.5


def _session(capture_scene, root: Path, truth: str, geometry: str, seed: int) -> Path:
    overrides = TRUTHS[truth][0]
    return capture_scene(
        "sim-sandpaper.toml",
        root / f"{truth}-{geometry}",
        [*SMALL, *overrides, *GEOMETRIES[geometry], f"scene.seed={seed}"],
    )


@pytest.mark.parametrize("geometry", sorted(GEOMETRIES))
@pytest.mark.parametrize("truth", sorted(TRUTHS))
def test_map_in_the_session_geometry(capture_scene, tmp_path, truth, geometry):
    _, fit, model, slope = TRUTHS[truth]
    session = _session(capture_scene, tmp_path, truth, geometry, 31)
    out = tmp_path / "analysis"
    analyze_session(session, out, models=fit, html=False, map_model=model)
    doc = json.loads((out / "report.json").read_text())
    summary = json.loads((out / "map_summary.json").read_text())
    rig = GEOMETRIES[geometry][0].split("=")[1].strip('"')
    assert summary["geometry"]["rig"] == rig and doc["map"]["geometry"]["rig"] == rig
    stats = summary["slope"]
    se = median_stderr(stats)
    bias = summary["estimator_bias"]["slope_rel"] * stats["median"]
    u = math.hypot(se, doc["map"]["comparison"]["slope"]["systematic"])
    assert abs(stats["median"] - slope - bias) <= Z_MAX * u, (stats["median"], u, bias)
    for p, c in doc["map"]["comparison"].items():
        if isinstance(c, dict) and c.get("uncertainty"):
            z = (c["difference"] - c["estimator_bias"]) / c["uncertainty"]
            assert abs(z) <= Z_MAX, (p, z, c)


@pytest.mark.parametrize("geometry", sorted(GEOMETRIES))
def test_colocated_assumption_misses_the_truth(capture_scene, tmp_path, geometry):
    """The control: the same vh-rough frames mapped as co-located are off by far more than se."""
    from acquisition.reader import read_session
    from analysis.maps.session import map_records
    from gonio.commands.analyze import analysis_config, frame_records, session_geometry

    session = _session(capture_scene, tmp_path, "vh-rough", geometry, 32)
    data = read_session(session)
    cfg = analysis_config(data.config, [], None)
    geo, _ = session_geometry(data.config)
    right = map_records(frame_records(data), cfg, "vh-rough", geometry=geo)
    wrong = map_records(frame_records(data), cfg, "vh-rough")
    se = median_stderr(right.summary["slope"])
    med_right = float(np.median(right.slope[right.valid]))
    med_wrong = float(np.median(wrong.slope[wrong.valid]))
    assert abs(med_right - 0.6) <= Z_MAX * se + abs(right.summary["estimator_bias"]["slope"])
    assert abs(med_wrong - 0.6) > 10 * Z_MAX * se, (med_wrong, se)

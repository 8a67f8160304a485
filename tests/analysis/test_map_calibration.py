"""Calibration of the per-pixel σ of the maps on simulated sessions of uniform slope: median
|error| / σ should be 0.674 (normal errors), two-sided bounds [0.6, 0.75]. NOT MET yet, kept as
strict xfail so that a fix shows: measured at 160 x 120 px, seed 3 (issue 13):
corrected-bk (n free) σ_m 0.43, σ_n 0.24 (σ too large: n is barely determined per pixel and held
in its bounds, where the linearised σ_n ~ 1 is meaningless); vh-rough σ_m 1.62 (σ too small: the
texture's resampling mismatch is correlated across angles, and the part of it that looks like a
slope change never shows in a pixel's residuals). A sandwich covariance with the angle-angle
covariance of ln I about its local mean gave 0.67 at 640 x 480 but depends on the smoothing scale
(0.67-0.86), so it is not in production."""

from __future__ import annotations

import numpy as np
import pytest

SMALL = ["scene.sensor.width=160", "scene.sensor.height=120", "scene.geometry.mm_per_px=0.32"]
VH = ['scene.material.model="vh-rough"', "scene.material.params={slope=0.6}"]


def _map(capture_scene, root, extra, model):
    from acquisition.reader import read_session
    from analysis.maps.session import map_records
    from gonio.commands.analyze import analysis_config, frame_records

    session = capture_scene("sim-sandpaper.toml", root / "s", [*SMALL, *extra, "scene.seed=3"])
    data = read_session(session)
    return map_records(frame_records(data), analysis_config(data.config, [], None), model)


def _ratio(value, sigma, valid, truth):
    return float(np.median(np.abs(value[valid] - truth) / sigma[valid]))


@pytest.mark.xfail(strict=True, reason="map σ not calibrated yet (module docstring)")
def test_corrected_bk_map_sigma_is_calibrated(capture_scene, tmp_path):
    r = _map(capture_scene, tmp_path, [], "corrected-bk")
    assert 0.6 <= _ratio(r.slope, r.slope_sigma, r.valid, 0.63) <= 0.75
    assert 0.6 <= _ratio(r.n, r.n_sigma, r.valid, 1.5) <= 0.75


@pytest.mark.xfail(strict=True, reason="map σ not calibrated yet (module docstring)")
def test_vh_rough_map_sigma_is_calibrated(capture_scene, tmp_path):
    r = _map(capture_scene, tmp_path, VH, "vh-rough")
    assert 0.6 <= _ratio(r.slope, r.slope_sigma, r.valid, 0.6) <= 0.75

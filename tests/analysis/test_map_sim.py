"""Roughness maps of scenes rendered by the simulated rig (sim.render): the map recovers the
spatial slope pattern of the scene option texture.slope_map, its summary agrees with the
single-window fit, and the outputs are written without NaN."""

from __future__ import annotations

import json

import numpy as np
import pytest
import tifffile

from analysis.fitting import fit_model
from analysis.maps import MAP_FILES, roughness_map
from sim.config import SceneConfig
from sim.render import render_radiance
from sim.scene import base_slope
from sim.texture import slope_multiplier

ANGLES = np.arange(0.0, 90.0, 5.0)


def scene_for(model, params, slope_map="none", amplitude=0.0, seed=0):
    return SceneConfig.model_validate(
        {
            "seed": seed,
            "material": {"model": model, "params": params},
            "texture": {"slope_map": slope_map, "slope_map_amplitude": amplitude},
            "sensor": {"width": 240, "height": 180},
            "geometry": {"mm_per_px": 0.25},
            "sample": {"width_mm": 40, "height_mm": 32},
        }
    )


def truth_at(scene, res):
    w, h = scene.sample.width_mm, scene.sample.height_mm
    u = (res.u[None, :] - 0.5) * w
    v = (res.v[:, None] - 0.5) * h
    return base_slope(scene.material) * slope_multiplier(scene.texture, u, v, w, h, scene.seed)


def noisy_frames(scene, rng, scale=1.0):
    """Expected photo-electrons per frame (1 s) with shot noise, in e-/s."""
    return {a: rng.poisson(render_radiance(scene, a) * scale).astype(np.float32) for a in ANGLES}


def test_map_recovers_a_gradient_slope_pattern():
    scene = scene_for("vh-rough", {"slope": 0.5}, "gradient", 0.3)
    frames = {a: render_radiance(scene, a) for a in ANGLES}
    res = roughness_map(frames, "vh-rough", block=4)
    truth = truth_at(scene, res)
    assert res.valid.all()
    err = np.abs(res.slope / truth - 1)
    assert np.max(err) < 5e-3  # noiseless: registration and edge blending only
    # the pattern itself: left-to-right increase of (1 +/- 0.3) m0
    cols = np.median(res.slope, axis=0)
    assert np.all(np.diff(cols) > 0)
    assert cols[0] == pytest.approx(0.5 * (1 - 0.3 * (1 - 2 * res.u[0])), rel=5e-3)


def test_map_recovers_patches_with_fresnel_rough_under_noise():
    scene = scene_for("fresnel-rough", {"slope": 0.6, "n": 1.5}, "patches", 0.4, seed=3)
    rng = np.random.default_rng(0)
    frames = noisy_frames(scene, rng)
    res = roughness_map(frames, "corrected-bk", block=4)
    truth = truth_at(scene, res)
    # away from patch borders the map matches each patch's slope within its own uncertainty
    edge = np.zeros_like(truth, dtype=bool)
    edge[:, 1:] |= truth[:, 1:] != truth[:, :-1]
    edge[:, :-1] |= truth[:, 1:] != truth[:, :-1]
    edge[1:, :] |= truth[1:, :] != truth[:-1, :]
    edge[:-1, :] |= truth[1:, :] != truth[:-1, :]
    inner = res.valid & ~edge
    assert inner.mean() > 0.6
    pull = (res.slope[inner] - truth[inner]) / res.slope_sigma[inner]
    assert abs(np.median(pull)) < 0.5
    assert np.percentile(np.abs(pull), 90) < 3.5
    for level in np.unique(truth):
        sel = inner & (truth == level)
        assert np.median(res.slope[sel]) == pytest.approx(level, rel=0.02)
    assert res.n is not None and np.all(np.isfinite(res.n))


@pytest.mark.parametrize(
    "model,params", [("vh-rough", {"slope": 0.45}), ("fresnel-rough", {"slope": 0.7, "n": 1.6})]
)
def test_summary_agrees_with_single_window_fit(model, params):
    scene = scene_for(model, params)
    rng = np.random.default_rng(1)
    frames = noisy_frames(scene, rng)
    res = roughness_map(frames, model, block=8)
    s = res.summary["slope"]
    # the issue-5 single-window fit on the same registered region (window mean, Poisson errors)
    win = res.summary["window_fit"]
    assert s["median"] == pytest.approx(win["slope"], rel=0.01)
    assert s["median"] == pytest.approx(params["slope"], rel=0.01)
    assert s["q25"] <= s["median"] <= s["q75"] and s["iqr"] >= 0
    # independent check with analysis.fitting on the plain window means of the frames
    means = np.array([frames[a][60:120, 100:140].mean() for a in ANGLES[:10]])
    se = np.sqrt(means / 2400.0)
    fit = fit_model(
        model,
        means / means[0],
        se / means[0],
        ANGLES[:10],
        fixed={"n": params["n"]} if "n" in params else None,
    )
    assert fit.params["slope"].value == pytest.approx(s["median"], rel=0.02)


def test_outputs_are_written_without_nan(tmp_path):
    scene = scene_for("fresnel-rough", {"slope": 0.6, "n": 1.5}, "gradient", 0.2)
    frames = noisy_frames(scene, np.random.default_rng(2))
    res = roughness_map(frames, "fresnel-rough", block=8, out_dir=tmp_path)
    for key in ("slope", "slope_sigma", "n", "n_sigma", "valid", "slope_png", "n_png", "summary"):
        assert (tmp_path / MAP_FILES[key]).is_file()
    slope = tifffile.imread(tmp_path / MAP_FILES["slope"])
    assert slope.dtype == np.float32 and slope.shape == res.slope.shape
    assert not np.isnan(slope).any() and np.array_equal(slope, res.slope)
    sigma = tifffile.imread(tmp_path / MAP_FILES["slope_sigma"])
    assert not np.isnan(sigma).any()
    summary = json.loads(
        (tmp_path / MAP_FILES["summary"]).read_text(), parse_constant=pytest.fail
    )  # strict JSON
    assert summary["model"] == "fresnel-rough" and summary["slope"]["count"] == int(res.valid.sum())
    png = (tmp_path / MAP_FILES["slope_png"]).read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_sample_narrower_than_block_gives_one_tile():
    scene = scene_for("vh-rough", {"slope": 0.5})
    frames = {a: render_radiance(scene, a) for a in ANGLES}
    res = roughness_map(frames, "vh-rough", block=4096)
    assert res.slope.shape == (1, 1) and res.valid.all()
    assert res.slope[0, 0] == pytest.approx(0.5, rel=2e-3)


def test_frames_without_a_sample_are_a_clear_error():
    with pytest.raises(ValueError, match="sample was found in no usable frame"):
        roughness_map({a: np.full((60, 80), 5.0) for a in ANGLES}, "vh-rough")
    with pytest.raises(ValueError, match="no per-pixel solver"):
        roughness_map({0.0: np.ones((4, 4))}, "lambert")


def test_distributed_scheduler_gives_the_same_map():
    distributed = pytest.importorskip("distributed")
    scene = scene_for("vh-rough", {"slope": 0.5}, "gradient", 0.3)
    frames = {a: render_radiance(scene, a) for a in ANGLES}
    local = roughness_map(frames, "vh-rough", block=4, chunk=16)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cl:
        remote = roughness_map(frames, "vh-rough", block=4, chunk=16, scheduler=cl.scheduler_address)
    assert np.array_equal(local.slope, remote.slope)

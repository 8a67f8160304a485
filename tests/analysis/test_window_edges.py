"""The window-edge chain on noiseless renders (issue 13): sub-pixel sample edges (eq. W4), windows
placed inside them, the texture correction (W2) trimming each side by its own lost texels.

The simulator renders every pixel as the exact area average of the texel radiance (sim.render, eq.
R2), so a noiseless frame's window mean divided by the model E albedo f(theta) / f(0) is the texture
mean over the window's texels, and after W2 the normalised window means must equal f(theta) / f(0).
What is left is the edge-estimation error that eq. W4 states (se_texture); the bounds below were fixed
from that before these scenes were run:

- every angle: |residual| <= 4 se_texture + 1e-6 (float32 rendering, measured 2e-7);
- the fit: a systematic error is harmless when it is small against the statistical one. With the
  photon-transfer noise the demo's frames carry (eq. N4: shot, read, PRNU, quantisation) as the
  temporal error, the noiseless slope must lie within 0.2 of its standard error of the truth (95 %
  intervals then still cover 94.5 %). Before the fix the demo scene's slope was 0.630152, 2.4 se.

The demo scene (sim-sandpaper) was the one looked at; the half-pixel shift of the frame (641 px
wide), a sample width off the pixel grid (0.0837 mm/px) and the bistatic rig were not.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from analysis import window as W
from analysis.fitting import fit_models
from analysis.models.geometry import RigGeometry

REPO = Path(__file__).resolve().parents[2]
ANGLES = np.arange(0.0, 86.0, 5.0)


def _noiseless(overrides: list[str]) -> dict:
    from gonio.config import load_config
    from sim.render import Renderer
    from sim.scene import model_factor

    cfg = load_config(REPO / "configs" / "sim-sandpaper.toml", overrides)
    scene = cfg.scene
    rig = RigGeometry(cfg.geometry.rig, cfg.geometry.camera_angle_deg)
    renderer = Renderer(scene, rig)
    images = [renderer.radiance(a).to_array().astype(np.float64) for a in ANGLES]
    views = [float(rig.view_deg(a)) for a in ANGLES]
    windows, outline = W.locate_windows(images, views, margin_px=8)
    z = np.zeros(images[0].shape, dtype=bool)
    # noiseless: no temporal spread to measure, so the statistics are made valid by hand
    stats = [
        replace(W.window_stats(im, [im], z, z, w), valid=True) for im, w in zip(images, windows, strict=True)
    ]
    corrected = W.add_texture_sampling(stats, views, 0.0)
    ti, tr, phi = rig.angles(ANGLES)
    f = np.array([float(model_factor(scene.material, a, b, c)) for a, b, c in zip(ti, tr, phi, strict=True)])
    return dict(cfg=cfg, windows=windows, stats=corrected, f=f, angles=(ti, tr, phi), outline=outline)


def _temporal_rel_se(mean_rate: float, pixels: int, cfg) -> float:
    """Relative temporal standard error of a one-frame window mean (eq. N4 of sim.sensor, PRNU
    counted as the analysis' high-pass counts it)."""
    s, t = cfg.scene.sensor, cfg.camera.exposure_s
    lam = mean_rate * t
    var = lam + s.read_noise_e**2 + (s.prnu * lam) ** 2 + s.gain_e_per_dn**2 / 12.0
    return float(np.sqrt(var / pixels) / lam)


CASES = [
    pytest.param([], id="demo"),
    pytest.param(["scene.sensor.width=641"], id="half-pixel-shift"),
    pytest.param(["scene.geometry.mm_per_px=0.0837"], id="off-grid-width"),
    pytest.param(["geometry.rig=bistatic", "geometry.camera_angle_deg=20"], id="bistatic"),
]


@pytest.mark.parametrize("overrides", CASES)
def test_noiseless_window_means_follow_the_model(overrides):
    run = _noiseless(overrides)
    st, f = run["stats"], run["f"]
    ref = st[0]
    assert ref.span is not None, "the reference window has no sub-pixel edges"
    for a, s, fi, w in zip(ANGLES, st, f, run["windows"], strict=True):
        if fi < 1e-3 or s.pixels == 0:  # nothing left to compare at grazing angles
            continue
        resid = (s.mean / ref.mean) / (fi / f[0]) - 1.0
        se = np.hypot(s.stderr_texture / s.mean, ref.stderr_texture / ref.mean)
        assert abs(resid) <= 4.0 * se + 1e-6, (a, resid, se, w.source, w.note)


@pytest.mark.parametrize("overrides", CASES)
def test_noiseless_slope_bias_is_small_against_its_error(overrides):
    run = _noiseless(overrides)
    st, f, cfg = run["stats"], run["f"], run["cfg"]
    keep = [i for i, s in enumerate(st) if s.pixels > 0 and f[i] > 0.0]
    ref = st[0]
    y = np.array([st[i].mean / ref.mean for i in keep])
    rel = [
        np.hypot(_temporal_rel_se(st[i].mean, st[i].pixels, cfg), st[i].stderr_texture / st[i].mean)
        for i in keep
    ]
    se = np.array(rel) * np.maximum(y, 0.0) + 1e-7  # 1e-7: the floor of a dark angle's error
    ti, tr, phi = (np.asarray(v)[keep] for v in run["angles"])
    fit = fit_models(["corrected-bk"], y, se, ti, tr, phi)["corrected-bk"]
    slope = fit.params["slope"]
    truth = cfg.scene.material.params["slope"]
    assert abs(slope.value - truth) <= 0.2 * slope.stderr, (slope.value, slope.stderr)


@pytest.mark.parametrize("left", [30.0, 30.25, 30.5, 30.8])
def test_sample_edges_are_sub_pixel(left):
    """A box-filtered textured sample (column texture 2 %) on a dark background: both edges within
    3 of their stated errors + 0.01 px, and the stated errors below 0.05 px."""
    rng = np.random.default_rng(int(left * 100))
    h, w, right = 120, 200, left + 131.4
    x = np.arange(w, dtype=float)
    cover = np.clip(np.minimum(x + 1.0, right) - np.maximum(x, left), 0.0, 1.0)
    tex = 1.0 + 0.02 * rng.standard_normal(w)
    img = np.tile(1000.0 * tex * cover + 5.0 * (1.0 - cover), (h, 1))
    region, why = W.detect_sample(img)
    assert region.any(), why
    e = W.sample_edges(img, region)
    assert e is not None
    for got, true, se in ((e.left, left, e.se_left), (e.right, right, e.se_right)):
        assert se < 0.05
        assert abs(got - true) <= 3.0 * se + 0.01, (got, true, se)


@pytest.mark.parametrize("seed", [3, 4, 5])
def test_saturated_tail_is_restored_in_the_mean(seed):
    """Eq. W5: a window whose brightest pixels (lognormal texture 15 %, shot noise, as the demo's
    0 deg frame) clip at the saturation level: the mean with the censored pixels' expected excess
    is within 3 of its stated error of the unclipped mean; as recorded it is below it."""
    rng = np.random.default_rng(seed)
    true = 12000.0 * np.exp(0.149 * rng.standard_normal(200_000))
    true += np.sqrt(true) * rng.standard_normal(true.size)
    sat_level = np.quantile(true, 1.0 - 3e-4)
    clipped = np.minimum(true, sat_level)
    sat = clipped >= sat_level
    excess, se = W.censored_excess(clipped, sat)
    frac = sat.mean()
    lost = true.mean() - clipped.mean()
    assert lost > 0.0
    assert abs(frac * excess - lost) <= 3.0 * frac * se + 1e-3 * lost, (frac * excess, lost, frac * se)


def test_a_window_without_edges_gets_the_symmetric_trim_of_the_reference_window():
    """A window without sub-pixel edges (here: its edges dropped) against a reference with them:
    eq. W2 on the reference window's own columns, within its eq. W3 error of the model."""
    from gonio.config import load_config
    from sim.render import Renderer
    from sim.scene import model_factor

    cfg = load_config(REPO / "configs" / "sim-sandpaper.toml", [])
    renderer = Renderer(cfg.scene)
    angles = [0.0, 30.0]
    images = [renderer.radiance(a).to_array().astype(np.float64) for a in angles]
    windows, _ = W.locate_windows(images, angles, margin_px=8)
    z = np.zeros(images[0].shape, dtype=bool)
    stats = [
        replace(W.window_stats(im, [im], z, z, w), valid=True) for im, w in zip(images, windows, strict=True)
    ]
    stats[1] = replace(stats[1], span=None)
    ref, s = W.add_texture_sampling(stats, angles, 0.0)
    f = [float(model_factor(cfg.scene.material, a)) for a in angles]
    resid = (s.mean / ref.mean) / (f[1] / f[0]) - 1.0
    assert s.stderr_texture > 0.0
    assert abs(resid) <= 4.0 * s.stderr_texture / s.mean, (resid, s.stderr_texture / s.mean)

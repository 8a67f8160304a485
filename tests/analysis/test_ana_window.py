"""Sample detection, the cos(theta) window, statistics (noise model W1-W3 of analysis.window, and
its calibration on simulated sessions) and invalid angles with reasons."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from analysis.window import (
    add_texture_sampling,
    detect_sample,
    erode,
    fixed_window,
    locate_windows,
    otsu_threshold,
    subwindow_means,
    window_stats,
)


def test_otsu_splits_two_levels():
    v = np.concatenate([np.full(1000, 0.1), np.full(500, 0.8)])
    t = otsu_threshold(v)
    assert 0.1 < t < 0.8


def test_detected_width_follows_cos_theta(synth):
    rng = np.random.default_rng(1)
    for theta in (0.0, 30.0, 60.0):
        img = synth.render(theta, 0.5, rng, width_px=140.0)
        region, why = detect_sample(img, 50)
        assert why == ""
        cols = np.flatnonzero(region.any(axis=0))
        width = cols[-1] - cols[0] + 1
        assert abs(width - 140.0 * np.cos(np.radians(theta))) <= 2.0


def test_locate_windows_predicts_dark_frames_and_empties_90(synth):
    rng = np.random.default_rng(2)
    angles = [0.0, 40.0, 80.0, 90.0]
    levels = [0.5, 0.3, 0.0, 0.0]  # at 80 deg the sample is as dark as the background
    imgs = [synth.render(a, lv, rng) for a, lv in zip(angles, levels, strict=True)]
    wins, outline = locate_windows(imgs, angles, margin_px=4, min_pixels=20)
    assert outline is not None and abs(outline.width - 140) <= 2
    assert [w.source for w in wins[:3]] == ["detected", "detected", "predicted"]
    expect = 140 * np.cos(np.radians(80)) - 2 * 4
    x0, _, x1, _ = wins[2].bbox
    assert abs((x1 - x0) - expect) <= 1.5
    assert wins[3].pixels == 0 and "edge-on" in wins[3].note


def test_erosion_margin_is_exact():
    m = np.zeros((40, 40), dtype=bool)
    m[5:35, 10:30] = True
    e = erode(m, 3)
    rows = np.flatnonzero(e.any(axis=1))
    cols = np.flatnonzero(e.any(axis=0))
    assert (rows[0], rows[-1], cols[0], cols[-1]) == (8, 31, 13, 26)


def test_fixed_window_shrinks_about_its_centre():
    w0 = fixed_window((100, 200), (50, 10, 100, 80), 0.0)
    w60 = fixed_window((100, 200), (50, 10, 100, 80), 60.0)
    assert w0.bbox == (50, 10, 150, 90)
    assert w60.bbox == (75, 10, 125, 90)
    assert fixed_window((100, 200), (50, 10, 100, 80), 90.0).pixels == 0


def _stats(img, win, **kw):
    return window_stats(img, [img], np.zeros(img.shape, bool), np.zeros(img.shape, bool), win, **kw)


def test_stats_mean_and_temporal_stderr(synth):
    rng = np.random.default_rng(4)
    img = synth.render(0.0, 0.5, rng, texture=0.0, noise=0.01)
    wins, _ = locate_windows([img], [0.0], margin_px=4, min_pixels=20)
    s = _stats(img, wins[0], min_pixels=20)
    assert s.valid and abs(s.mean - 0.502) < 0.002
    assert s.stderr_pixels == pytest.approx(0.01 / np.sqrt(s.pixels), rel=0.1)
    assert s.stderr_temporal == pytest.approx(0.01 / np.sqrt(s.pixels), rel=0.1)
    assert s.stderr == s.stderr_temporal and s.stderr_texture == 0.0


def test_temporal_stderr_ignores_a_smooth_texture_and_gradients():
    """A fixed texture (grain 2 px, 10 %) and an illumination gradient are not temporal noise:
    the high-pass estimate stays at noise / sqrt(N) while the pixel spread grows 10-fold."""
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(41)
    h, w = 120, 160
    grain = gaussian_filter(rng.standard_normal((h, w)), 2.0)
    grain *= 0.1 / grain.std()
    img = np.full((h, w), 0.002)
    img[15:105, 10:150] = 0.5 * (1.0 + grain[15:105, 10:150]) + np.linspace(0, 0.05, 140)[None, :]
    noise = 0.004
    img = img + noise * rng.standard_normal((h, w))
    wins, _ = locate_windows([img], [0.0], margin_px=4, min_pixels=20)
    s = _stats(img, wins[0], min_pixels=20)
    expect = noise / np.sqrt(s.pixels)
    assert s.stderr_temporal == pytest.approx(expect, rel=0.1)
    assert s.stderr_pixels > 10 * expect


def _box_filtered(theta, tex, shape=(120, 200), level=0.5, background=0.002):
    """A sample of tex.shape[1] texels (1 px each at 0 deg) turning about the centre column: each
    pixel the exact mean of the texels under it (eq. R2 of sim.render), edges blended."""
    h, w = shape
    rows, n = tex.shape
    c = np.cos(np.radians(theta))
    s = np.clip((np.arange(w + 1) - w / 2) / c + n / 2, 0.0, n)
    cums = np.concatenate([np.zeros((rows, 1)), np.cumsum(tex, axis=1)], axis=1)
    k = np.arange(n + 1)
    integ = np.array([np.interp(s, k, row) for row in cums])
    width = np.diff(s)
    cover = c * width
    sample = np.divide(np.diff(integ, axis=1), width, out=np.zeros((rows, w)), where=width > 0)
    img = np.full(shape, background)
    r0 = (h - rows) // 2
    img[r0 : r0 + rows] = level * sample * cover + background * (1.0 - cover)
    return img


def test_texture_sampling_corrects_nested_windows():
    """The same sample texture (grain 2 texels, 10 %) at every angle, noise-free: the window at
    theta loses the edge texels of the reference's window; eq. W4 takes their texture out of the
    mean (the error shrinks several-fold) and leaves an error bar of the size of what remains. The
    frame is 201 px wide, so texels and the reference's pixels meet at a half-pixel phase: the
    error model takes that phase as unknown (with texels on the pixel grid a cut inside a column is
    exact and the stated error conservative, rms pull 0.07)."""
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(8)
    grain = gaussian_filter(rng.standard_normal((90, 150)), 2.0, mode="wrap")
    tex = 1.0 + 0.1 * grain / grain.std()
    angles = np.arange(0.0, 71.0, 10.0)
    stats = []
    for a in angles:
        img = _box_filtered(a, tex, shape=(120, 201))
        z = np.zeros(img.shape, bool)
        win = locate_windows([img], [a], margin_px=6, min_pixels=20)[0][0]
        stats.append(window_stats(img, [img], z, z, win, min_pixels=20))
    out = add_texture_sampling(stats, angles, 0.0)
    assert out[0].mean == stats[0].mean and out[0].stderr_texture > 0.0
    raw = np.array([s.mean for s in stats]) / stats[0].mean - 1.0
    fixed = np.array([s.mean for s in out]) / out[0].mean - 1.0
    ses = np.array([s.stderr for s in out]) / out[0].mean
    assert np.sqrt(np.mean(fixed**2)) < 0.5 * np.sqrt(np.mean(raw**2)), (raw, fixed)
    pulls = fixed[1:] / ses[1:]
    assert 0.2 < np.sqrt(np.mean(pulls**2)) < 3.0, pulls


def _true_model_chi2(capture_scene, tmp, seed):
    from gonio.commands.analyze import analyze_session

    sess = capture_scene("sim-sandpaper.toml", tmp / f"s{seed}", [f"scene.seed={seed}"])
    rep = analyze_session(sess, tmp / f"a{seed}", models="corrected-bk", html=False)
    return float(rep.data["fits"]["corrected-bk"]["chi2_reduced"])


def test_true_model_reduced_chi2_is_calibrated_over_seeds(capture_scene, tmp_path):
    """Noise model W1-W3 on simulated sandpaper sessions (texture 15 %, one frame per angle): the
    true model's (corrected-bk) reduced chi^2 has its median over 9 seeds in [0.7, 1.4] (the
    median of chi^2_15 / 15 is 0.96). Seeds 30-38 were not among those looked at while building
    the model (2-10, 20-26). Measured: 1.08 (eqs. W4-W5; 0.90 with W2-W3); before (texture
    counted as pixel noise) 0.25."""
    chi2 = [_true_model_chi2(capture_scene, tmp_path, seed) for seed in range(30, 39)]
    med = float(np.median(chi2))
    assert 0.7 <= med <= 1.4, chi2


def test_frame_spread_enters_stderr(synth):
    rng = np.random.default_rng(5)
    base = synth.render(0.0, 0.5, rng, texture=0.0, noise=0.001)
    frames = [base * f for f in (0.9, 1.0, 1.1)]  # flicker between frames
    mean = np.mean(frames, axis=0)
    wins, _ = locate_windows([mean], [0.0], margin_px=4, min_pixels=20)
    z = np.zeros(mean.shape, bool)
    s = window_stats(mean, frames, z, z, wins[0], min_pixels=20)
    assert s.frames == 3
    assert s.stderr == s.stderr_frames
    assert s.stderr_frames == pytest.approx(0.1 * 0.5 / np.sqrt(3), rel=0.05)


def test_invalid_reasons(synth):
    rng = np.random.default_rng(6)
    img = synth.render(0.0, 0.5, rng)
    wins, _ = locate_windows([img], [0.0], margin_px=4, min_pixels=20)
    win = wins[0]
    sat = np.zeros(img.shape, bool)
    sat[win.mask] = True
    s = window_stats(img, [img], sat, np.zeros_like(sat), win, min_pixels=20)
    assert not s.valid and s.reason.startswith("clipped")
    s = window_stats(img, [img], np.zeros_like(sat), sat, win, min_pixels=20)
    assert not s.valid and s.reason.startswith("underexposed")
    s = window_stats(img, [img], np.zeros_like(sat), np.zeros_like(sat), win, min_pixels=10**7)
    assert not s.valid and "too few" in s.reason
    empty = fixed_window(img.shape, (0, 0, 10, 10), 90.0)
    s = _stats(img, empty)
    assert not s.valid and "no sample pixels" in s.reason
    assert all(np.isfinite([s.mean, s.std, s.stderr]))


def test_uniform_and_noise_frames_find_no_sample():
    rng = np.random.default_rng(7)
    for img in (np.zeros((50, 60)), rng.normal(0.1, 0.01, (50, 60))):
        region, why = detect_sample(img, 20)
        assert not region.any() and why
    wins, outline = locate_windows([np.zeros((50, 60))], [0.0])
    assert outline is None and wins[0].source == "none" and "not found" in wins[0].note


@settings(max_examples=25, deadline=None)
@given(theta=st.floats(0.0, 89.0), margin=st.integers(0, 12))
def test_predicted_window_width_property(theta, margin):
    from analysis.window import SampleOutline, predicted_window

    out = SampleOutline(axis_x=100.0, width=150.0, y0=10, y1=90, theta_deg=0.0)
    w = predicted_window((100, 200), out, theta, margin)
    expect = 150.0 * np.cos(np.radians(theta)) - 2 * margin
    if expect < 1.0:
        assert w.pixels <= 2 * 80
    else:
        x0, y0, x1, y1 = w.bbox
        assert abs((x1 - x0) - expect) <= 1.0 + 1e-9
        assert (y0, y1) == (10 + margin, 90 - margin)


def test_subwindows_adapt_to_narrow_windows():
    img = np.ones((60, 60))
    win = fixed_window((60, 60), (29, 0, 3, 60), 0.0)
    means = subwindow_means(img, win, n=4)
    assert means.size >= 2 and np.allclose(means, 1.0)

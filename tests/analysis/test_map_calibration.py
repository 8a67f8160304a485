"""Calibration of the per-pixel σ of the maps on simulated sessions of uniform slope (160 x 120 px,
sandpaper texture): median |error| / σ should be 0.674 (normal errors).

Why it was not (measured at seed 3 before the fix): vh-rough 1.62 (σ 2.4x too small: the texture
is resampled from a different footprint at every angle, and the part of that drift that looks like
a slope change moves the estimate without a residual; 0.76 with the texture switched off);
corrected-bk 0.43 (m) and 0.24 (n) (σ too large: n is barely determined per pixel and held in its
bounds, where the linearised σ_n ~ 1 is meaningless; 0.41 / 0.44 without texture). The fix: the
marginal variances over the bounded n range where the linearisation does not resolve n
(`solve_corrected_bk`, Eq. V2; Eq. V3 where a far basin of χ²(n) sits beside a narrow minimum),
then one scale per parameter from the map's own second differences (`analysis.maps.calibrate`,
Eqs. C1-C2; lag chosen on seeds 3-4, looked at on 5-6), times the shape factor of the errors'
distribution (Eq. C3: the residuals about T_p minus the estimator's median bias, their own second
differences; chosen on 640 x 480 seeds 14-17 and 160 x 120 seeds 3-6).

Checks, bounds fixed before these seeds (46-48; 640 x 480: 40-42) were run. Seeds 7-9 and 20-22, the
held-out seeds until Eq. V3, were seen by a rejected candidate of V3/C3, so the lead replaced them
with seeds nobody had run before the rule was final:
- per seed, the median of |error| / σ over all valid pixels lies in [0.6, 0.75];
- pooled over the seeds, pixels on a 2L-spaced grid (L the calibration lag: errors of pixels that
  far apart are nearly independent) with |error| ≤ 0.6745 σ: a two-sided exact binomial test of
  p = 1/2 at the 0.1 % level (too many hits, σ too wide, fails as well as too few)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binomtest

from analysis.maps.calibrate import LAG

SMALL = ["scene.sensor.width=160", "scene.sensor.height=120", "scene.geometry.mm_per_px=0.32"]
VH = ['scene.material.model="vh-rough"', "scene.material.params={slope=0.6}"]
SEEDS = (46, 47, 48)
SEEDS_640 = (40, 41, 42)


def _map(capture_scene, root, extra, model, seed, size=SMALL):
    from acquisition.reader import read_session
    from analysis.maps.session import map_records
    from gonio.commands.analyze import analysis_config, frame_records

    session = capture_scene("sim-sandpaper.toml", root / f"s{seed}", [*size, *extra, f"scene.seed={seed}"])
    data = read_session(session)
    return map_records(frame_records(data), analysis_config(data.config, [], None), model)


def _stats(results, name, truth, scale=1.0):
    """Per-seed median of |error| / σ, and the pooled grid hits and count (module docstring)."""
    medians, hits, total = [], 0, 0
    for r in results:
        value, sigma = getattr(r, name), getattr(r, f"{name}_sigma") * scale
        ok = r.valid & np.isfinite(sigma)
        ratio = np.abs(value - truth) / np.where(ok, sigma, 1.0)
        medians.append(float(np.median(ratio[ok])))
        grid = np.zeros_like(ok)
        grid[:: 2 * LAG, :: 2 * LAG] = True
        sel = ok & grid
        hits += int(np.count_nonzero(ratio[sel] <= 0.6744897501960817))
        total += int(np.count_nonzero(sel))
    return medians, hits, total


def _calibrated(results, name, truth, scale=1.0):
    medians, hits, total = _stats(results, name, truth, scale)
    assert total >= 200, total
    return (
        all(0.6 <= m <= 0.75 for m in medians),
        binomtest(hits, total, 0.5).pvalue > 1e-3,
        medians,
        hits,
        total,
    )


@pytest.fixture(scope="module")
def vh_maps(capture_scene, tmp_path_factory):
    root = tmp_path_factory.mktemp("vh")
    return [_map(capture_scene, root, VH, "vh-rough", s) for s in SEEDS]


def test_corrected_bk_map_sigma_is_calibrated(capture_scene, tmp_path):
    results = [_map(capture_scene, tmp_path, [], "corrected-bk", s) for s in SEEDS]
    for name, truth in (("slope", 0.63), ("n", 1.5)):
        medians_ok, binomial_ok, *numbers = _calibrated(results, name, truth)
        assert medians_ok and binomial_ok, (name, numbers)


def test_vh_rough_map_sigma_is_calibrated(vh_maps):
    medians_ok, binomial_ok, *numbers = _calibrated(vh_maps, "slope", 0.6)
    assert medians_ok and binomial_ok, numbers


@pytest.fixture(scope="module")
def bk_maps_640(capture_scene, tmp_path_factory):
    root = tmp_path_factory.mktemp("bk640")
    return [_map(capture_scene, root, [], "corrected-bk", s, size=[]) for s in SEEDS_640]


def test_corrected_bk_n_sigma_medians_at_640x480(bk_maps_640):
    """At the config's own 640 x 480 (grain ~4 px) the errors of n are peaked with heavy tails
    (most pixels close, a few far: n is barely determined per pixel and bounded), so the median of
    the second differences overstated the median of one error: σ_n ~20 % too wide with Eq. C2
    alone (median 0.56 on seeds 12-13). With Eqs. V3 and C3 (chosen on seeds 14-17): 0.675-0.68
    on seeds 20-22. Bounds as above, fixed before these held-out seeds (40-42) ran."""
    medians, hits, total = _stats(bk_maps_640, "n", 1.5)
    assert total >= 200, total
    assert all(0.6 <= m <= 0.75 for m in medians), (medians, hits, total)


def test_corrected_bk_n_sigma_binomial_at_640x480(bk_maps_640):
    """The two-sided binomial at 640 x 480 (was a strict xfail: 2382 of 5040 grid pixels within
    0.6745 σ, p = 1e-4, σ_n ~5 % too narrow). The causes (measured on seeds 14-17, not these):
    ~11 % of the pixels (n-hat in 1.05-1.2) kept a linearised σ_n ~0.12 beside a far basin of
    χ²(n) holding most of the likelihood (median |error| / σ 3.9 there, no hit), now the whole
    profile's variance (Eq. V3 of solve_corrected_bk); and Eq. C3 paired errors with other pixels'
    σ and centred them on the median of the estimates, +0.05 above the truth (the estimator's own
    bias), now each error keeps its σ and T_p − bias is the centre. Rules fixed on seeds 14-17 (and
    160 x 120 seeds 3-6) before these held-out seeds (40-42) ran: 2439/5040, p = 0.023."""
    medians, hits, total = _stats(bk_maps_640, "n", 1.5)
    assert binomtest(hits, total, 0.5).pvalue > 1e-3, (medians, hits, total)


@pytest.mark.parametrize("scale", [0.7, 1.4])
def test_the_checks_fail_for_a_sigma_too_small_or_too_wide(vh_maps, scale):
    """The same checks reject σ 0.7 or 1.4 times the calibrated one: they can fail both ways."""
    medians_ok, binomial_ok, *numbers = _calibrated(vh_maps, "slope", 0.6, scale)
    assert not medians_ok and not binomial_ok, numbers


def _v3(chi2, nodes, n_hat, var_local, s2=1.0, compiled=False):
    """σ_n of Eq. V3 for one pixel's χ²(n) at the nodes (β flat), numpy or compiled."""
    from analysis.maps.solve_corrected_bk import _marginal_var

    c, b = chi2[:, None].astype(np.float64), np.zeros((nodes.size, 1))
    one = (np.array([x], dtype=np.float64) for x in (s2, 0.0, n_hat, var_local, 0.0, 0.0, 0.0))
    s2a, vbn, nh, vl, ch, bh, vlb = one
    if not compiled:
        return float(np.sqrt(_marginal_var(c, b, nodes, s2a, vbn, nh, vl, ch, bh, vlb)[0][0]))
    from analysis.maps.scan_kernel import marginal_var

    vn, vb = np.empty(1), np.empty(1)
    cols = np.zeros(1, dtype=np.int64)
    marginal_var(c, b, nodes, np.gradient(nodes), s2a, vbn, cols, nh, vl, ch, bh, vlb, vn, vb)
    return float(np.sqrt(vn[0]))


@pytest.mark.parametrize("compiled", [False, True])
def test_v3_variance_limits(compiled):
    """Eq. V3 on the solver's own scan nodes: a narrow quadratic minimum alone gives the
    linearised σ (the nodes cannot resolve it: 0.01 wide, nodes 0.085 apart); the same minimum
    beside a plateau of Δχ² = 1.5 (the far basin) gives the σ of the whole profile likelihood,
    against a 200 001-point integral of the same profile (trapezoid on 28 nodes: within 10 %)."""
    from analysis.maps.solve_corrected_bk import scan_nodes

    nodes = scan_nodes((1.0001, 3.0), 24)
    n_hat, sig = 1.1234, 0.01
    alone = (nodes - n_hat) ** 2 / sig**2
    assert _v3(alone, nodes, n_hat, sig**2, compiled=compiled) == pytest.approx(sig, rel=1e-9)
    sig = 0.1

    def profile(n):
        return np.minimum((n - n_hat) ** 2 / sig**2, 1.5)

    fine = np.linspace(nodes[0], nodes[-1], 200_001)
    like = np.exp(-0.5 * profile(fine))
    mean = np.sum(like * fine) / np.sum(like)
    want = np.sqrt(np.sum(like * (fine - mean) ** 2) / np.sum(like))
    got = _v3(profile(nodes), nodes, n_hat, sig**2, compiled=compiled)
    assert want > 4 * sig
    assert got == pytest.approx(want, rel=0.1), (got, want)

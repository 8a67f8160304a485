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

Checks, bounds fixed before these seeds (56-58; 640 x 480: 50-52) were run. Seeds 7-9 and 20-22,
the held-out seeds until Eq. V3, were seen by a rejected candidate of V3/C3; 46-48 and 40-42 judged
V3/C3 before V2/V3 took the second moments about n̂ and C3 its three medians over the same triples
(constants re-checked on seeds 14-17 and 3-6 only: the 24 neighbours kept), so these seeds had
been run by nobody when that rule was final:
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
SEEDS = (56, 57, 58)
SEEDS_640 = (50, 51, 52)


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
    on seeds 20-22; second moments about n̂ (V2/V3) and C3 over one set of triples: 0.658-0.670 on
    seeds 14-17. Bounds as above, fixed before these held-out seeds (50-52) ran: 0.658-0.664."""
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
    160 x 120 seeds 3-6) before seeds 40-42 ran: 2439/5040, p = 0.023. With the second moments
    about n̂ and C3 over one set of triples: 3419/6720 (p 0.15) on seeds 14-17, then on these
    held-out seeds (50-52) 2563/5040 (p 0.23)."""
    medians, hits, total = _stats(bk_maps_640, "n", 1.5)
    assert binomtest(hits, total, 0.5).pvalue > 1e-3, (medians, hits, total)


@pytest.mark.parametrize("scale", [0.7, 1.4])
def test_the_checks_fail_for_a_sigma_too_small_or_too_wide(vh_maps, scale):
    """The same checks reject σ 0.7 or 1.4 times the calibrated one: they can fail both ways."""
    medians_ok, binomial_ok, *numbers = _calibrated(vh_maps, "slope", 0.6, scale)
    assert not medians_ok and not binomial_ok, numbers


def _v3(chi2, nodes, n_hat, var_local, s2=1.0, compiled=False, beta=None, var_beta_n=0.0, var_local_b=0.0):
    """(σ_n, σ_β) of Eq. V3 for one pixel's χ²(n) and profiled β(n) at the nodes (β̂ = β(n̂);
    default β ≡ 0), numpy or compiled."""
    from analysis.maps.solve_corrected_bk import _marginal_var

    b = np.zeros((nodes.size, 1)) if beta is None else np.asarray(beta, dtype=np.float64)[:, None]
    c = chi2[:, None].astype(np.float64)
    beta_hat = 0.0 if beta is None else float(np.interp(n_hat, nodes, beta))
    one = (
        np.array([x], dtype=np.float64)
        for x in (s2, var_beta_n, n_hat, var_local, 0.0, beta_hat, var_local_b)
    )
    s2a, vbn, nh, vl, ch, bh, vlb = one
    if not compiled:
        vn, vb = _marginal_var(c, b, nodes, s2a, vbn, nh, vl, ch, bh, vlb)
    else:
        from analysis.maps.scan_kernel import _marginal_buf
        from analysis.maps.solve_corrected_bk import trapezoid_weights

        vn, vb = _marginal_buf(c, b, nodes, trapezoid_weights(nodes), 0, *(
            float(x[0]) for x in (s2a, vbn, nh, vl, ch, bh, vlb)), np.empty((2, 2 * nodes.size)))
    return float(np.sqrt(np.ravel(vn)[0])), float(np.sqrt(np.ravel(vb)[0]))


def _dense(profile, nodes, n_hat, beta_of_n=None, var_beta_n=0.0):
    """The second moments about n̂ (and β(n̂)) of exp(−profile(n) / 2) over the nodes' range, flat
    in n, by a 200 001-point sum; β at n: β(n) with variance var_beta_n."""
    fine = np.linspace(nodes[0], nodes[-1], 200_001)
    like = np.exp(-0.5 * profile(fine))
    sn = np.sqrt(np.sum(like * (fine - n_hat) ** 2) / np.sum(like))
    if beta_of_n is None:
        return sn
    dev = beta_of_n(fine) - beta_of_n(n_hat)
    return sn, np.sqrt(np.sum(like * (dev**2 + var_beta_n)) / np.sum(like))


@pytest.mark.parametrize("compiled", [False, True])
def test_v3_variance_limits(compiled):
    """Eq. V3 on the solver's own scan nodes gives the second moments about the reported n̂, β̂
    (what |n̂ − truth| / σ is judged by), not about the likelihood's mean:
    - a narrow quadratic minimum alone gives the linearised σ (the nodes cannot resolve it: 0.01
      wide, nodes 0.085 apart), on either bound as well (not √(1 − 2/π) σ, the half-normal's sd);
    - a quadratic basin the nodes resolve (Eq. V2 alone), n̂ on the upper bound: σ, against a
      200 001-point integral (trapezoid on 28 nodes: within 2 %);
    - the same narrow minimum beside a plateau of Δχ² = 1.5 (the far basin) gives the rms about n̂
      of the whole profile likelihood, against the dense integral (within 10 %), and with a linear
      β(n) = β̂ + c (n − n̂), its conditional variance var_β|n > 0 at every node and the local
      term's linearised c² σ_L² + var_β|n, the σ_β of that dense integral (within 10 %)."""
    from analysis.maps.solve_corrected_bk import scan_nodes

    nodes = scan_nodes((1.0001, 3.0), 24)
    n_hat, sig = 1.1234, 0.01
    for centre in (n_hat, nodes[0], nodes[-1]):
        alone = (nodes - centre) ** 2 / sig**2
        assert _v3(alone, nodes, centre, sig**2, compiled=compiled)[0] == pytest.approx(sig, rel=1e-9)
    wide = 0.5
    resolved = (nodes - nodes[-1]) ** 2 / wide**2
    want = _dense(lambda n: (n - nodes[-1]) ** 2 / wide**2, nodes, nodes[-1])
    assert want == pytest.approx(wide, rel=0.01)
    assert _v3(resolved, nodes, nodes[-1], 0.0, compiled=compiled)[0] == pytest.approx(want, rel=0.02)
    sig = 0.1

    def profile(n):
        return np.minimum((n - n_hat) ** 2 / sig**2, 1.5)

    c, vbn = -0.4, 0.003**2

    def beta_of_n(n):
        return 0.2 + c * (n - n_hat)

    want_n, want_b = _dense(profile, nodes, n_hat, beta_of_n, vbn)
    got_n, got_b = _v3(
        profile(nodes),
        nodes,
        n_hat,
        sig**2,
        compiled=compiled,
        beta=beta_of_n(nodes),
        var_beta_n=vbn,
        var_local_b=c**2 * sig**2 + vbn,
    )
    assert want_n > 8 * sig
    assert got_n == pytest.approx(want_n, rel=0.1), (got_n, want_n)
    assert want_b > 2 * abs(c) * sig
    assert got_b == pytest.approx(want_b, rel=0.1), (got_b, want_b)


@pytest.mark.parametrize("seed", [10, 11, 12])
def test_c3_scale_takes_its_medians_over_the_same_triples(seed):
    """Eq. C3's three medians run over the same triples S (those with the 24 neighbours): normal
    errors of sd 1 reported as σ = 0.5 (scale 2) inside, sd 3 in the 2L band along the edges that
    S leaves out. With k of C2 over all triples (the band's too) the scale read 2.17-2.18 (seeds
    0-2, looked at before this tolerance was fixed; 1.92-1.95 over S)."""
    from analysis.maps.calibrate import RING, scale_parts

    rng = np.random.default_rng(seed)
    ny, nx = 240, 320
    truth = 1.0 + 0.001 * np.arange(nx)[None, :] + 0.002 * np.arange(ny)[:, None]
    sd = np.full((ny, nx), 3.0)
    reach = RING * LAG
    sd[reach:-reach, reach:-reach] = 1.0
    x = truth + sd * rng.standard_normal((ny, nx))
    k, r, _ = scale_parts(x, np.full((ny, nx), 0.5), np.ones((ny, nx), dtype=bool))
    assert k > 2.15
    assert k * r == pytest.approx(2.0, rel=0.06), (k, r)

"""Calibration of the per-pixel σ of the maps on simulated sessions of uniform slope (160 x 120 px,
sandpaper texture): median |error| / σ should be 0.674 (normal errors).

Why it was not (measured at seed 3 before the fix): vh-rough 1.62 (σ 2.4x too small: the texture
is resampled from a different footprint at every angle, and the part of that drift that looks like
a slope change moves the estimate without a residual; 0.76 with the texture switched off);
corrected-bk 0.43 (m) and 0.24 (n) (σ too large: n is barely determined per pixel and held in its
bounds, where the linearised σ_n ~ 1 is meaningless; 0.41 / 0.44 without texture). The fix: the
marginal variances over the bounded n range where the linearisation does not resolve n
(`solve_corrected_bk`, Eq. V2), then one scale per parameter from the map's own second
differences (`analysis.maps.calibrate`, Eqs. C1-C2; lag chosen on seeds 3-4, looked at on 5-6),
times the shape factor of the errors' distribution (Eq. C3, chosen on 640 x 480 seeds 12-13).

Checks, bounds fixed before these seeds (7-9) were run:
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
SEEDS = (7, 8, 9)
SEEDS_640 = (20, 21, 22)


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
    alone (median 0.56 on seeds 12-13). With the shape factor of Eq. C3 (chosen on seeds 12-13):
    0.69-0.71 there. Bounds as above, fixed before these held-out seeds (20-22) ran."""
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
    160 x 120 seeds 3-6) before these held-out seeds ran."""
    medians, hits, total = _stats(bk_maps_640, "n", 1.5)
    assert binomtest(hits, total, 0.5).pvalue > 1e-3, (medians, hits, total)


@pytest.mark.parametrize("scale", [0.7, 1.4])
def test_the_checks_fail_for_a_sigma_too_small_or_too_wide(vh_maps, scale):
    """The same checks reject σ 0.7 or 1.4 times the calibrated one: they can fail both ways."""
    medians_ok, binomial_ok, *numbers = _calibrated(vh_maps, "slope", 0.6, scale)
    assert not medians_ok and not binomial_ok, numbers

"""The Gauss-Hermite class of grouped calls evaluated across the points (GH8, bk_series_kernel._gh_class):
its results against the same points evaluated by _one (small calls, < 256 points, which never take the
grouped path) for call sizes around the grouping threshold and the chunk edges, its fallback to _one,
and its accuracy against mpmath up to g = 1e12 (where Loader's series form keeps the exponents'
absolute accuracy)."""

from __future__ import annotations

import sys
from pathlib import Path

import mpmath as mp
import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from series_reference import series_mp  # noqa: E402

from analysis.models import exponential_series, gaussian_series  # noqa: E402

FUNCS = {"gauss": gaussian_series, "exp": exponential_series}
GROUP_MIN = 256  # bk_series_kernel._GROUP_MIN
CHUNK = 512  # bk_series_kernel._CHUNK


def _pool(kind: str, seed: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(g, q, Gauss-Hermite by _one) for n points with g log-uniform in 1e2..1e12 and q from negligible
    to dominant (q^2/(4g) log-uniform in 1e-6..1e3), the method read from calls of 200 points (_one)."""
    rng = np.random.default_rng(seed)
    g = 10 ** rng.uniform(2.0, 12.0, n)
    q = np.sqrt(4 * g * 10 ** rng.uniform(-6.0, 3.0, n))
    quad = np.concatenate([FUNCS[kind](g[i:i + 200], q[i:i + 200], 1e-10).quadrature
                           for i in range(0, n, 200)])
    return g, q, quad


def _agree(kind: str, g: np.ndarray, q: np.ndarray, tol: float) -> None:
    """One call on all the points against calls of one point each (_one): the same method, nodes and
    terms; the logs within the tolerance's bound (max(tol, 1e-13 |ln S|)); the bounds to 1e-12."""
    big = FUNCS[kind](g, q, tol)
    one = [FUNCS[kind](g[i:i + 1], q[i:i + 1], tol) for i in range(g.size)]
    lv = np.array([r.log_value[0] for r in one])
    assert np.array_equal(big.quadrature, np.array([r.quadrature[0] for r in one]))
    assert np.array_equal(big.n_terms, np.array([r.n_terms[0] for r in one]))
    assert np.all(np.abs(big.log_value - lv) <= np.maximum(tol, 1e-13 * np.maximum(1.0, np.abs(lv))))
    b = np.array([r.bound[0] for r in one])
    assert np.all(np.abs(big.bound - b) <= 1e-12 * b)
    if g.size < GROUP_MIN:  # not grouped: _one's own results, bit for bit
        assert np.array_equal(big.log_value, lv)


@pytest.mark.parametrize("kind", ["gauss", "exp"])
@pytest.mark.parametrize("size", [GROUP_MIN - 1, GROUP_MIN, GROUP_MIN + 1, CHUNK - 1, CHUNK, CHUNK + 1,
                                  2 * CHUNK + 1])
def test_quadrature_points_across_the_points_equal_one(kind: str, size: int) -> None:
    """Calls of Gauss-Hermite points only (every point a candidate of the class: the chunks fill at
    512) and, at the same size, mixed with the other methods (a chunk then ends elsewhere)."""
    g, q, quad = _pool(kind, 3 if kind == "gauss" else 4, 4000)
    gi = np.flatnonzero(quad)[:size]
    assert gi.size == size
    _agree(kind, g[gi], q[gi], 1e-10)
    _agree(kind, g[:size], q[:size], 1e-15)


@pytest.mark.parametrize("kind", ["gauss", "exp"])
def test_candidates_that_fail_the_rule_fall_back_to_one(kind: str) -> None:
    """Points whose peak start is past the class's prefilter (m0 >= 1564) but whose window stays below
    m = 4096 are summed by _one's walks, bit for bit, in the same chunks as points of the class."""
    rng = np.random.default_rng(17)
    g = rng.uniform(1600.0, 4500.0, 600)  # m0 ~ g: m0 + 16 sqrt(g) > 4096 from g ~ 3150
    q = rng.uniform(0.0, 50.0, g.size)
    big = FUNCS[kind](g, q, 1e-10)
    small = np.concatenate([FUNCS[kind](g[i:i + 200], q[i:i + 200], 1e-10).log_value
                            for i in range(0, g.size, 200)])
    walk = ~big.quadrature
    assert walk.sum() > 100 and big.quadrature.sum() > 10
    assert np.array_equal(big.log_value[walk], small[walk])


def _ln_integral_mp(kind: str, g: float, q: float) -> float:
    """ln of the integral over real m of the summand e^-g g^m / Gamma(m+1) h(m), 45 digits (m ln g and
    ln Gamma(m+1) cancel to ~1e-12 of their size at g = 1e12), over
    +-60 widths sqrt(g) of m = g in 24 pieces (the peak of these points lies near m = g: q^2/(4g) <= 30);
    it differs from the integer sum by ~exp(-2 pi^2 g), nothing at g >= 1e4."""
    with mp.workdps(45):
        G, Q = mp.mpf(g), mp.mpf(q)
        lg = mp.log(G)

        def t(m: mp.mpf) -> mp.mpf:
            h = mp.exp(-Q * Q / (4 * m)) / m if kind == "gauss" else m / (m * m + Q * Q) ** mp.mpf(1.5)
            return mp.exp(m * lg - G - mp.loggamma(m + 1)) * h

        w = mp.sqrt(G)
        edges = [G - 60 * w + k * 5 * w for k in range(25)]
        return float(mp.log(mp.quad(t, edges)))


@pytest.mark.parametrize("kind", ["gauss", "exp"])
def test_quadrature_across_the_points_against_mpmath_up_to_g_1e12(kind: str) -> None:
    """Grouped calls (300 points) at g = 1e4..1e12: the class's results within the tolerance of a
    high-precision reference (series_reference below g = 3e4, the integral of the summand above)."""
    gs = np.array([2e4, 1e6, 1e8, 1e9, 1e10, 1e11, 1e12])
    qs = np.sqrt(4.0 * gs * np.array([1e-3, 30.0, 0.1, 3.0, 1.0, 1e-2, 10.0]))
    g = np.resize(gs, 300)
    q = np.resize(qs, 300)
    for tol in (1e-10, 1e-15):
        res = FUNCS[kind](g, q, tol)
        assert np.all(res.quadrature[:gs.size])
        assert np.all(res.bound <= 2 * tol)
        for i in range(gs.size):
            ref = (float(mp.log(series_mp(kind, gs[i], qs[i]))) if gs[i] < 3e4
                   else _ln_integral_mp(kind, gs[i], qs[i]))
            err = abs(res.log_value[i] - ref)
            assert err <= max(tol, 2e-14 * abs(ref)), f"{kind} tol={tol} g={gs[i]:.3g}: error {err:.3g}"

"""The series kernel's vectorised exp and log (analysis/models/vexp.py): their error over the whole
argument range against numpy and mpmath, and their exact values at the ends. Tolerance fixed in advance: a
relative error of at most 4e-16 (two units in the last place at 1) wherever exp(x) is a normal
double, at most one subnormal unit (2^-1074) below."""

from __future__ import annotations

import mpmath as mp
import numpy as np
from numba import njit

from analysis.models.vexp import slog, vexp, vlog

TINY = 2.2250738585072014e-308  # the smallest normal double
SUB_ULP = 4.9406564584124654e-324  # 2^-1074


def _apply(kernel, x: np.ndarray) -> np.ndarray:  # noqa: ANN001 (a numba kernel)
    """kernel(x, out, n) on a contiguous float64 copy of x: out."""
    x = np.ascontiguousarray(x, dtype=float)
    out = np.empty_like(x)
    kernel(x, out, x.size)
    return out


def _vexp(x: np.ndarray) -> np.ndarray:
    return _apply(vexp, x)


def test_relative_error_over_the_whole_range_against_np_exp() -> None:
    """3.2 million arguments: uniform over the normal range, dense near 0 (where r is the whole
    argument), at the reduction's seams (x = (k + 1/2) ln 2, where k changes) and near the ends."""
    rng = np.random.default_rng(11)
    seams = (np.arange(-1020, 1022) + 0.5) * np.log(2.0)
    x = np.concatenate([rng.uniform(-708.39, 709.78, 2_000_000), rng.uniform(-1.0, 1.0, 1_000_000),
                        rng.uniform(-1e-8, 1e-8, 100_000), seams, np.nextafter(seams, np.inf),
                        np.nextafter(seams, -np.inf), rng.uniform(709.0, 709.78, 50_000),
                        rng.uniform(-708.39, -700.0, 50_000)])
    ref = np.exp(x)
    got = _vexp(x)
    assert np.all(ref >= TINY) and np.all(np.isfinite(ref))
    rel = np.abs(got / ref - 1.0)
    assert rel.max() <= 4e-16, f"max relative error {rel.max():.3g} at x = {x[rel.argmax()]!r}"


def test_relative_error_against_mpmath() -> None:
    """2000 arguments against 40-digit exp (np.exp itself is not exact): the same 4e-16."""
    rng = np.random.default_rng(12)
    x = np.concatenate([rng.uniform(-708.39, 709.78, 1500), rng.uniform(-1.0, 1.0, 500)])
    got = _vexp(x)
    with mp.workdps(40):
        rel = [abs(mp.mpf(float(v)) / mp.exp(mp.mpf(float(a))) - 1) for a, v in zip(x, got, strict=True)]
    assert float(max(rel)) <= 4e-16


def test_subnormal_results_within_one_unit() -> None:
    """-745.13 < x < -708.4: the result is subnormal, rounded once from p 2^k1 (exact) by 2^k2;
    within one subnormal unit of the exact value (mpmath), as np.exp's."""
    rng = np.random.default_rng(13)
    x = np.concatenate([rng.uniform(-745.13, -708.4, 3000), [-745.13, -744.44, -708.4]])
    got = _vexp(x)
    with mp.workdps(40):
        exact = np.array([float(mp.exp(mp.mpf(float(a)))) for a in x])  # rounded once, to nearest
    assert np.all(np.abs(got - exact) <= SUB_ULP)
    assert np.all(got > 0.0)


def test_exact_values_at_the_ends() -> None:
    """exp(0) = 1; 0 for x <= -745.14 and -inf; inf from 709.79 on and at inf; NaN stays NaN;
    the largest and smallest finite results as np.exp's."""
    x = np.array([0.0, -0.0, -745.14, -745.2, -746.0, -1e300, -np.inf, 709.79, 710.0, 1e300, np.inf])
    got = _vexp(x)
    assert got[0] == 1.0 and got[1] == 1.0
    assert np.all(got[2:7] == 0.0)
    assert np.all(got[7:] == np.inf)
    assert np.isnan(_vexp(np.array([np.nan]))[0])
    edge = np.array([709.78, 709.782712893384, -745.133, -745.1332191019411])
    with np.errstate(under="ignore"):
        ref = np.exp(edge)
    got = _vexp(edge)
    assert np.all(np.isfinite(got)) and np.all(got > 0.0)
    assert np.all(np.abs(got[:2] / ref[:2] - 1.0) <= 4e-16)
    assert np.all(np.abs(got[2:] - ref[2:]) <= SUB_ULP)


def test_only_the_first_n_are_written() -> None:
    x = np.linspace(-5.0, 5.0, 37)
    out = np.full(37, -1.0)
    vexp(x, out, 20)
    assert np.all(out[20:] == -1.0)
    assert np.all(np.abs(out[:20] / np.exp(x[:20]) - 1.0) <= 4e-16)


# vlog / slog (SERIES7): fdlibm's log. Tolerance fixed in advance: one unit in the last place of the
# result against np.log (itself within one unit), relative error <= 2.3e-16 against 40-digit mpmath.


def _vlog(x: np.ndarray) -> np.ndarray:
    return _apply(vlog, x)


def test_vlog_within_one_unit_of_np_log_over_the_whole_range() -> None:
    """3 million arguments: log-uniform over the normal range, [0.5, 2] (where the reduction's
    seam at sqrt(2)/2 and the result's zero at 1 lie), around 1, subnormals and the seams."""
    rng = np.random.default_rng(21)
    seams = np.array([0.7071067811865475, 0.7071067811865476, 1.4142135623730951, 1.414213562373095])
    x = np.concatenate([10 ** rng.uniform(-307.5, 308.2, 1_500_000), rng.uniform(0.5, 2.0, 1_000_000),
                        1.0 + rng.uniform(-1e-6, 1e-6, 200_000), rng.uniform(0.0, TINY, 100_000)[1:],
                        seams, np.ldexp(seams, 300), [SUB_ULP, TINY, 1.0, 2.0, 0.5, 1.7976931348623157e308]])
    x = x[x > 0.0]
    ref = np.log(x)
    got = _vlog(x)
    units = np.abs(got - ref) / np.spacing(np.maximum(np.abs(ref), TINY))
    assert units.max() <= 1.0, f"{units.max():.3g} units at x = {x[units.argmax()]!r}"
    assert got[x == 1.0][0] == 0.0


def test_vlog_against_mpmath() -> None:
    rng = np.random.default_rng(22)
    x = np.concatenate([10 ** rng.uniform(-307.0, 308.0, 1500), rng.uniform(0.5, 2.0, 500)])
    x = x[x != 1.0]
    got = _vlog(x)
    with mp.workdps(40):
        rel = [abs((mp.mpf(float(v)) - mp.log(mp.mpf(float(a)))) / mp.log(mp.mpf(float(a))))
               for a, v in zip(x, got, strict=True)]
    assert float(max(rel)) <= 2.3e-16


def test_vlog_ends_and_the_scalar_form() -> None:
    """-inf at 0 (either sign), inf at inf, NaN below 0 and at NaN; slog (the inlined scalar form the
    kernel's vectorised loops use) gives vlog's values."""
    got = _vlog(np.array([0.0, -0.0, np.inf, -1.0, -np.inf, np.nan]))
    assert got[0] == -np.inf and got[1] == -np.inf and got[2] == np.inf
    assert np.all(np.isnan(got[3:]))
    x = np.array([1e-310, 0.3, 1.0, 7.5, 1e300])
    assert np.array_equal(_slog_loop(x), _vlog(x))


@njit(cache=True)
def _slog_loop(x: np.ndarray) -> np.ndarray:
    out = np.empty_like(x)
    for i in range(x.size):
        out[i] = slog(x[i])
    return out

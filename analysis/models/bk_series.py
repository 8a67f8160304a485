"""The Beckmann-Kirchhoff diffuse series (Eq. 1, Gaussian correlation; models.md, exponential
correlation), summed in log space with a tolerance and a cost that stays bounded as g grows.

Both series are Poisson expectations of a smooth weight h(m):

    S(g, q) = e^-g sum_{m>=1} g^m / m! * h(m)
    Gaussian correlation (Eq. 1):        h(m) = exp(-q^2 / (4 m)) / m
    exponential correlation (models.md): h(m) = m / (m^2 + q^2)^(3/2)

with g = sigma^2 vz^2 and q = |vxy| T (both dimensionless). The summand t_m is never formed as
g^m / m! in floating point. Its logarithm l(m) is evaluated directly and the sum is a log-sum-exp.

Algorithm (per point, in the compiled kernel bk_series_kernel.py: numba, run as an extension module
compiled ahead of time, bk_series_compiled.py, loaded when a series is first evaluated), choosing
the cheapest exact representation:
1. Peak. Gauss: m0 = g exp(W(2a/g^2)/2) solves ln(m/g) = a/m^2 (a = q^2/4), uniformly good from
   the Poisson peak m ~ g to the a-dominated m ~ sqrt(a / ln(m/g)); exp: m0 = g. Where
   t_2 <= t_1 (Gaussian terms are log-concave) the walk starts at m = 1 and no peak is needed.
   The width w = (-l'')^(-1/2) comes from a Stirling model of l at m0.
2. Exact walk (terms decreasing from m = 1, peaks below m = 9, peaks whose left tail reaches
   m = 1 and that the proven stride rule of step 3 does not take, peaks that no rule strides by
   2 or more): the integer terms are summed outward from the peak until a geometric bound of each tail
   is below tol/2 of the partial sum. Both kinds are log-concave in m (gauss for m >= 2, exp for
   m >= 4: l'' <= -1/(m+1) + 2/m^2), so the ratio of the last two terms bounds all later ones.
   The terms relative to the start term m_c are computed in blocks of 16 per side, each as the exp
   of its exponent relative to m_c (d ln g with ln g split so that d ln g_hi is exact, ln m! -
   ln m_c! from the double-double table, p d/(m m_c) for exp(p/m_c - p/m); exp: times
   h(m)/h(m_c)), all 16 exps in one vectorised loop (vexp.py), and the tail test runs once per
   block (a block may sum up to 15 terms past the point where a per-term test would have stopped;
   they are counted); an exact walk's left side whose rest down to m = 1 fits in its next block sums
   that rest and ends (nothing is left to bound); the start term itself is evaluated in Loader's
   form (below), or from the double-double ln m! table for m <= 15.
3. Strided walk (wide peaks, window below m ~ 4096, m = 1 at least 2D + 10 below the peak in
   ln t, D = ln(8/tol)): the walk on every h-th integer (terms as exp of exponents relative to the
   start, ln m! from a double-double table, long double Stirling series), times h, i.e. the trapezoidal rule
   of the smooth summand on integer nodes. By the Poisson summation formula its aliasing is the
   characteristic function of the peak at 2 pi/h, exp(-w^2 (1 - cos 2 pi/h)) for a Poisson peak;
   h is the largest stride keeping 4 of those below tol/4, with w taken 15 % smaller because the
   exp(-a/m) factor and the cut at m = 1 raise it (measured; tests compare with the exact sum);
   this rule is used from h = 4 on only (at h = 2 and 3 dense samples found errors up to 2 tol).
   Each tail of a strided walk stops at 3/8 tol of the partial sum, so that the tails and the
   aliasing (tol/4) make a reported bound <= tol by construction.
   Where that rule allows no stride (m = 1 near the peak, g ~ 30-100, or h < 4), a proven one
   may. The identity h sum_j t(r + j h) - S = sum_(k=1)^(h-1) T(2 pi k/h) e^(2 pi i k r/h), with
   T(theta) = sum_(m>=1) t_m e^(-i m theta), is exact with the cut included (the terms below m = 1
   are zero), so a strided walk may stop at the last member >= 1 of its class. The weight is a
   Laplace transform, h(m) = int_0^inf e^(-m s) phi(s) ds with phi(s) = J0(2 sqrt(p s)) (gauss,
   p = q^2/4; |phi| <= 1) or s J0(q s) (exp; |phi| <= s), so that
       T(theta) = e^-g int_0^inf phi(s) (exp(g e^(-s - i theta)) - 1) ds,
       |T(theta)| <= e^-g int_0^g psi(ln(g/u)) |exp(u e^(-i theta)) - 1| du/u   (u = g e^-s),
   psi = 1 or s. Bounding |e^w - 1| by e^|w| - 1 on u <= 1 and by e^(u cos theta) + 1 above gives
   e^-g B(c) for every theta with cos theta <= c (e^(u cos theta) <= e^(u c); bk_series_kernel.
   _alias_b: Ein(1) and ln g terms, and for c > 0 the smaller of e^(g c/2) ln(g/2) + e^(g c) 2/(g c)
   and e^(g c) ln g, the second so that c = cos(pi/2) = 6e-17 does not bar stride 4); k = 1, h-1 at
   cos(2 pi/h), the others at most cos(4 pi/h). The stride
   comes from the bound's leading term against an estimate of S (one less if the whole bound then
   exceeds tol/8 of it), and the walk is kept only if the bound is <= tol/4 of the walk's own sum
   (else the exact walk); it needs g >= 2, which the rule checks, and is not evaluated where its
   smallest possible value, e^-g (Ein(1) + ln g) (gauss), already exceeds tol/8 of the estimate of
   S (no stride could pass there). The bound holds for any p, but it ignores
   the q-factor's smoothing, so it strides only where e^-g is small against tol S; tests check it
   against 30-digit sums of every residue class.
4. Gauss-Hermite (windows beyond m ~ 4096): the integral of the smooth summand, which differs from
   the integer sum by about 2 exp(-2 pi^2 w^2), with N = 6..32 nodes from a table of the largest
   skewness |c3| each N handles at the tolerance level (calibrated against a 96-node rule). l(m)
   is evaluated in Loader's form: ln Poisson(m; g) = -bd0(m, g) - ln(2 pi m)/2 - stirlerr(m),
   with the deviance bd0 = m ln(m/g) + g - m and ln(m/g) summed as series in (m-g)/(m+g) near
   m = g, so the exponent keeps its absolute accuracy even at g = 1e12.

The work is bounded: about 2 sqrt(2 D) w / h terms for any width (h grows with w), at most a few
hundred where a wide peak touches m = 1 (g ~ 30-60), and 6-32 nodes beyond. The result carries the
number of terms or nodes, whether quadrature was used, and the bound reached. Calls of 256 points or
more are evaluated grouped by quarters of ln g (a stable counting sort in the kernel: neighbouring points
then take the same method and branches predict); each point's result does not depend on the order.
The logarithms every point needs (ln g, each walk's and each quadrature's final ln of its sum) are
taken for the whole call in one vectorised log (vexp.vlog), the gauss peaks' starts and their
widths in vectorised pre-passes, and in grouped calls the points whose terms decrease from m = 1 have their
walk's first two blocks (8 terms, then 16 where the tail test failed) summed across the points (the
walk's own operations, so the same bits), and the
gauss points that take Gauss-Hermite are evaluated across the points (bk_series_kernel._gh_class:
_one's tests, Newton step and rule in vector loops, the nodes with the points of one rule inner on a
branch-free form of Loader's l(m); within rounding of _one's, the same nodes, method and bound).
bench/bench_series.py measures error against mpmath and cost in np.exp-equivalents per point.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, Literal, NamedTuple

import numpy as np

Kind = Literal["gauss", "exp"]

_NTAB = 1 << 15
DEFAULT_TOL = 1e-15


class SeriesResult(NamedTuple):
    """Result of a series evaluation (arrays of the broadcast shape of g and q); immutable.
    A NamedTuple rather than a frozen dataclass: a fit makes ~100 calls of 18 points, where the
    dataclass's __init__ alone cost ~4 us of a ~10 us call (bench/results/series.md).

    value: the series; log_value: its natural logarithm (-inf where the value is exactly 0),
    which stays finite where value underflows; n_terms: terms summed (method "sum") or quadrature
    nodes (method "quadrature"); quadrature: True where the integral form was used; bound:
    estimated relative error from truncation or quadrature (rounding adds ~1e-14); tol: requested.
    """

    value: np.ndarray
    log_value: np.ndarray
    n_terms: np.ndarray
    quadrature: np.ndarray
    bound: np.ndarray
    tol: float

    @property
    def max_terms(self) -> int:
        """The largest number of terms or nodes used for any element."""
        return int(np.max(self.n_terms)) if self.n_terms.size else 0


_GH_SIZES = (6, 8, 10, 12, 16, 20, 24, 32)
# Largest |c3| (cubic coefficient of the log summand in the Gauss-Hermite variable) for which the
# N-node rule meets the tolerance level. Calibrated against a 96-node rule over Poisson-dominated
# and q-dominated peaks (g = 3 .. 1e8); bench/bench_series.py shows the achieved errors.
_GH_C3MAX = {
    "loose": ((6, 0.03), (8, 0.10), (10, 0.14), (12, 0.2)),  # tol >= 1e-7
    # tol >= 1e-11:
    "mid": ((6, 0.003), (8, 0.018), (10, 0.04), (12, 0.047), (16, 0.085), (20, 0.12), (24, 0.15)),
    "tight": ((8, 0.003), (10, 0.01), (12, 0.015), (16, 0.03), (20, 0.045), (24, 0.06), (32, 0.08)),
}


_PI_LD = np.longdouble("3.14159265358979323846264338327950288")


def _lnfact_longdouble(n: int) -> np.ndarray:
    """ln m! for m < n in long double: a running sum below 16, Stirling's series above. With an
    80-bit long double (x86) the hi + lo split is within 1.2e-14 of mpmath up to m = 32767
    (measured once); where long double is a plain double the lo row is 0 and the table has the
    rounding of a double, half an ulp of ln m! (~2e-12 at m = 4096)."""
    m = np.arange(n).astype(np.longdouble)
    out = np.empty(n, dtype=np.longdouble)
    out[:16] = np.concatenate(([0.0], np.cumsum(np.log(m[1:16]))))
    mb = m[16:]
    r2 = 1.0 / (mb * mb)
    coef = (1.0 / 12, -1.0 / 360, 1.0 / 1260, -1.0 / 1680, 1.0 / 1188, -691.0 / 360360, 1.0 / 156,
            -3617.0 / 122400)
    poly = np.full_like(mb, np.longdouble(coef[-1]))
    for c in reversed(coef[:-1]):
        poly = poly * r2 + np.longdouble(c)
    out[16:] = (mb + 0.5) * np.log(mb) - mb + 0.5 * np.log(2 * _PI_LD) + poly / mb
    return out


@lru_cache(maxsize=1)
def _tables() -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Kernel tables, built once per process: rows -ln m! - ln m and -ln m! as double-doubles
    (hi row, lo row) and 1/m, for m < 2^15; the Gauss-Hermite rules (row 2k nodes, row 2k+1
    ln weight + x^2); per tolerance level the rows (|c3| limit, rule index, nodes, largest node)."""
    m = np.arange(_NTAB, dtype=float)
    lnfact = _lnfact_longdouble(_NTAB)
    lnm = np.log(np.maximum(m, 1.0).astype(np.longdouble))  # index 0 is never used
    invm = 1.0 / np.maximum(m, 1.0)
    rows = []
    for t in (-lnfact - lnm, -lnfact):
        hi = t.astype(float)
        rows += [hi, (t - hi).astype(float)]
    tabs = np.ascontiguousarray(np.stack(rows + [invm]))
    nmax = max(_GH_SIZES)
    gh = np.zeros((2 * len(_GH_SIZES), nmax))
    for k, n in enumerate(_GH_SIZES):
        x, wt = np.polynomial.hermite.hermgauss(n)
        gh[2 * k, :n], gh[2 * k + 1, :n] = x, np.log(wt) + x * x
    rules = {
        level: np.array([(c, _GH_SIZES.index(n), n, gh[2 * _GH_SIZES.index(n), n - 1]) for n, c in table])
        for level, table in _GH_C3MAX.items()
    }
    return tabs, gh, rules


def _flat(x: np.ndarray) -> np.ndarray:
    """A writable C-contiguous 1-d view or copy: the one array type the kernel is compiled for
    (a read-only input would otherwise compile, and cache, a second specialisation)."""
    f = x.ravel()
    return f if f.flags.writeable and f.flags.c_contiguous else f.copy()


_KERNEL: list[Any] = []  # the compiled kernel, imported on the first evaluation


def _kernel() -> Any:
    """The compiled kernel, loaded on the first evaluation (bk_series_compiled: the ahead-of-time
    module, without importing numba; the import is not repeated in every call: it cost ~3 us)."""
    if not _KERNEL:
        from .bk_series_compiled import load_kernel

        _KERNEL.append(load_kernel())
    return _KERNEL[0]


def kernel_tables(tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The series kernel's tables at tolerance `tol`: (tabs, gh, the rules of the level `tol` picks:
    "loose" for tol >= 1e-7, "mid" for tol >= 1e-11, else "tight"); the one place that choice is
    made (the compiled fitter's form reads it too, prepared_forms.series_compiled)."""
    tabs, gh, rules = _tables()
    return tabs, gh, rules["loose" if tol >= 1e-7 else ("mid" if tol >= 1e-11 else "tight")]


def _series(kind: Kind, g: np.ndarray, vxy_t: np.ndarray, tol: float, over_g: bool) -> SeriesResult:
    series_kernel = _kernel()
    if not (1e-16 <= tol <= 1e-2):
        raise ValueError(f"tol must be in [1e-16, 1e-2] (got {tol!r})")
    g = np.asarray(g, dtype=float)
    q = np.asarray(vxy_t, dtype=float)
    if g.shape != q.shape:
        g, q = np.broadcast_arrays(g, q)
    shape = g.shape
    tabs, gh, rules = kernel_tables(tol)
    out = np.empty((3,) + shape)
    nterms = np.empty(shape, dtype=np.int64)
    quad = np.empty(shape, dtype=np.bool_)
    bad = series_kernel(kind == "gauss", _flat(g), _flat(q), float(tol), over_g, tabs, gh, rules,
                        out.reshape(3, -1), nterms.reshape(-1), quad.reshape(-1))
    if bad:
        raise ValueError("g must be finite and >= 0" if bad == 1 else "vxy_t must be finite and >= 0")
    return SeriesResult(out[1], out[0], nterms, quad, out[2], tol)


def gaussian_series(g: np.ndarray | float, vxy_t: np.ndarray | float, tol: float = DEFAULT_TOL, *,
                    over_g: bool = False) -> SeriesResult:
    """e^-g sum_{m>=1} g^m / (m! m) exp(-vxy_t^2 / (4m)) (Eq. 1 without pi T^2 F^2 / A).

    g = sigma^2 vz^2 >= 0 and vxy_t = |vxy| T >= 0 are dimensionless and broadcast. ``over_g``
    returns the series divided by g (finite at g = 0, where it equals exp(-vxy_t^2/4)).
    """
    return _series("gauss", g, vxy_t, tol, over_g)


def exponential_series(g: np.ndarray | float, vxy_t: np.ndarray | float, tol: float = DEFAULT_TOL, *,
                       over_g: bool = False) -> SeriesResult:
    """e^-g sum_{m>=1} g^m / m! * m / (m^2 + vxy_t^2)^(3/2) (models.md, exponential correlation,
    without 2 pi T^2 F^2 / A). ``over_g`` divides by g (finite at g = 0: 1/(1 + vxy_t^2)^(3/2))."""
    return _series("exp", g, vxy_t, tol, over_g)

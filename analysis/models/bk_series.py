"""The Beckmann-Kirchhoff diffuse series (Eq. 1, Gaussian correlation; models.md, exponential
correlation), summed in log space with a tolerance and a cost that stays bounded as g grows.

Both series are Poisson expectations of a smooth weight h(m):

    S(g, q) = e^-g sum_{m>=1} g^m / m! * h(m)
    Gaussian correlation (Eq. 1):        h(m) = exp(-q^2 / (4 m)) / m
    exponential correlation (models.md): h(m) = m / (m^2 + q^2)^(3/2)

with g = sigma^2 vz^2 and q = |vxy| T (both dimensionless). The summand t_m is never formed as
g^m / m! in floating point. Its logarithm l(m) is evaluated directly and the sum is a log-sum-exp.

Algorithm (vectorised over arrays of g and q):
1. The peak m* of l on m >= 1 is found by safeguarded Newton iterations on a Stirling model of
   l'(m). With a = q^2/4 the peak moves from the Poisson peak m ~ g to m ~ sqrt(a / ln(m/g)), so
   it is not assumed to sit at g. The window [m* - dl, m* + dr] where l has dropped by
   D = ln(1/tol) + ln 8 is found by Newton iterations on the same model. l is concave there, so
   the iterates approach the edge from outside and the window is conservative.
2. "sum": when the peak is narrow or close to m = 1, the integer terms of the window are summed
   exactly (ln m! from a table of scipy.special.gammaln). The tails left out are bounded a
   posteriori from the ratio of the two outermost terms. The Gaussian-correlation terms are
   log-concave in m, so the tails are bounded by geometric series. For the exponential
   correlation, t_{m+1}/t_m <= g/m and, for m >= 16, t_{m-1}/t_m <= m^3 / (g (m-1)^2). The
   window is widened where the bound exceeds tol.
3. "quadrature": when the peak is wide (width w = (-l'')^(-1/2) >= max(2, sqrt(D / 2 pi^2)))
   and far from m = 1 (m* - dl >= 2), the sum over integers is replaced by the integral of the
   smooth summand. By the Poisson summation formula the two differ by about
   2 exp(-2 pi^2 w^2) (below 1e-34 for w >= 2). The integral is computed with the trapezoidal
   rule on a fixed number of nodes (about 30 for tol = 1e-15). That rule converges geometrically
   for analytic integrands: its error is about 2 exp(-2 pi^2 (w/h)^2) with step h = w / kappa.
   Here l(m) is evaluated in Loader's form: ln Poisson(m; g) = -bd0(m, g) - ln(2 pi m)/2 -
   stirlerr(m), with the deviance bd0 = m ln(m/g) + g - m summed as a series near m = g. The
   exponent therefore keeps its absolute accuracy (~1e-15) even at g = 1e12, where m ln g and
   ln m! are both ~3e13.

The work is bounded: at most a few hundred terms (the worst case is g ~ 50-100, where the peak is
neither narrow nor far from m = 1) and about 30 nodes for any larger g, whatever its size. The
result carries the method, the number of terms or nodes, and the bound it reached.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import numpy as np

Kind = Literal["gauss", "exp"]

_NTAB = 1 << 15
_M = np.arange(_NTAB, dtype=float)
DEFAULT_TOL = 1e-15


@dataclass(frozen=True)
class SeriesResult:
    """Result of a series evaluation (arrays of the broadcast shape of g and q).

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
    """ln m! for m < n in long double: a running sum below 16, Stirling's series above (absolute
    error ~5e-14 at m = 3e4 with an 80-bit long double; where long double is a double, ~1e-12)."""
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
    (hi row, lo row), 1/m (m < 2^15); the
    Gauss-Hermite rules (row 2k nodes, row 2k+1 ln weight + x^2); per tolerance level the rows
    (|c3| limit, rule index, nodes, largest node)."""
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


def _series(kind: Kind, g: np.ndarray, vxy_t: np.ndarray, tol: float, over_g: bool) -> SeriesResult:
    from .bk_series_kernel import series_kernel  # numba is imported only when a series is evaluated

    if not (1e-16 <= tol <= 1e-2):
        raise ValueError(f"tol must be in [1e-16, 1e-2] (got {tol!r})")
    g = np.asarray(g, dtype=float)
    q = np.asarray(vxy_t, dtype=float)
    if g.shape != q.shape:
        g, q = np.broadcast_arrays(g, q)
    shape = g.shape
    tabs, gh, rules = _tables()
    level = "loose" if tol >= 1e-7 else ("mid" if tol >= 1e-11 else "tight")
    out = np.empty((3,) + shape)
    nterms = np.empty(shape, dtype=np.int64)
    quad = np.empty(shape, dtype=np.bool_)
    bad = series_kernel(kind == "gauss", g.ravel(), q.ravel(), float(tol), over_g, tabs, gh, rules[level],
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

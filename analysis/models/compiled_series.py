"""The B-K series forms of `prepared_forms.series_form` (geometrical factors "bk" and "vh") as
functions numba compiles into the fitter's compiled solver (analysis/fitting/compiled.py). Imported
only when that solver is built: it imports numba through bk_series_kernel.

Every compiled form has the signature

    values(P, geo, tol, out, tabs, gh, rules) -> int

P (m, k): m parameter vectors in the registry's order, natural units (here sigma, T, wavelength in
micrometres); geo (rows, n): the form's geometry rows (`prepared_forms.series_compiled`: ln c + ln G,
s^2 = (cos ti + cos tr)^2, rho = |vxy| / k); tol: the series' relative tolerance; out (n, m): the
model's values; tabs, gh, rules: the series kernel's tables (bk_series._tables, rules at tol's
level). Returns 0, else the series kernel's error code. The values are series_form's, term for term:

    ln I = ln c + ln G + 2 (ln T + ln(k sigma)) + ln(S / g),  g = (k sigma)^2 s^2,  q = k T rho,
    k = 2 pi / lambda   (Eq. 1; S / g from bk_series_kernel.series_kernel with over_g)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .bk_series_kernel import series_kernel


@njit(error_model="numpy")
def _values(gauss: bool, P: np.ndarray, geo: np.ndarray, tol: float, out: np.ndarray, tabs: np.ndarray,
            gh: np.ndarray, rules: np.ndarray) -> int:
    n, m = geo.shape[1], P.shape[0]
    g = np.empty(n * m)
    q = np.empty(n * m)
    pre = np.empty(n * m)
    kk, kt, lt = np.empty(m), np.empty(m), np.empty(m)  # per parameter vector: k sigma, k T, 2 ln(T k sigma)
    for j in range(m):
        k = 2.0 * np.pi / P[j, 2]
        kk[j] = k * P[j, 0]
        kt[j] = k * P[j, 1]
        lt[j] = 2.0 * (math.log(P[j, 1]) + math.log(kk[j]))
    for i in range(n):  # row-major (n, m), as series_form's broadcast
        ln_geo, s2, rho = geo[0, i], geo[1, i], geo[2, i]
        for j in range(m):
            t = i * m + j
            g[t] = kk[j] * kk[j] * s2
            q[t] = kt[j] * rho
            pre[t] = ln_geo + lt[j]
    res = np.empty((3, n * m))
    nterms = np.empty(n * m, np.int64)
    quad = np.empty(n * m, np.bool_)
    bad = series_kernel(gauss, g, q, tol, True, tabs, gh, rules, res, nterms, quad)
    if bad:
        return bad
    for i in range(n):
        for j in range(m):
            t = i * m + j
            out[i, j] = math.exp(pre[t] + res[0, t])
    return 0


@njit(error_model="numpy")
def gauss_values(P: np.ndarray, geo: np.ndarray, tol: float, out: np.ndarray, tabs: np.ndarray,
                 gh: np.ndarray, rules: np.ndarray) -> int:
    """Eq. 1, Gaussian correlation (module docstring)."""
    return _values(True, P, geo, tol, out, tabs, gh, rules)


@njit(error_model="numpy")
def exp_values(P: np.ndarray, geo: np.ndarray, tol: float, out: np.ndarray, tabs: np.ndarray,
               gh: np.ndarray, rules: np.ndarray) -> int:
    """The exponential-correlation series of models.md (module docstring, c = 2 pi)."""
    return _values(False, P, geo, tol, out, tabs, gh, rules)

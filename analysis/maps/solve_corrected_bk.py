"""Per-pixel Fresnel-corrected B-K fit ("fresnel-rough" / "corrected-bk"): variable projection on
n over all pixels at once (a χ²(n) scan as matrix products), then batched exact Newton steps in n.

Eq. (13) in Eq. (4), co-located: I(θ) = s · [1 − f(θ, n)]² · exp(−tan²θ / (4 m²)). In the log
domain with a = ln s and β = 1/(4 m²),

    ln I(θ_j) = a − β t_j + L_j(n),          t_j = tan²θ_j,  L_j(n) = 2 ln[1 − f(θ_j, n)]     (V1)

(`analysis.maps.design` derives t_j and L_j(n) from `analysis.models` for any geometry and checks
this separation). L_j(n) is tabulated on nodes uniform in z = ln(n − 1) and interpolated with a
cubic spline (`FresnelTable`; 801 nodes on [1.0001, 3] interpolate to < 1e-9, measured against the
model in tests and in `bench/bench_map.py`).

Algorithm (weights w_jp ≥ 0, y_jp = ln I_jp, all pixels p in array operations):
1. variable projection on a grid: for fixed n, (V1) is linear in (a, β), so the profile
   χ²_p(n) = min_{a, β∈[β_lo, β_hi]} Σ_j w_jp (y_jp − a + β t_j − L_j(n))² is closed form. On the
   N scan nodes n_k (`scan_nodes`: uniform in n on [1.05, n_hi], 24 by default, plus nodes uniform
   in ln(n − 1) towards n = 1) every sum it needs is a matrix product of the angle-only tables
   D_jk = L_j(n_k), D'_jk = L'_j(n_k) with per-pixel arrays: with t, y centred per pixel
   (δt = t − t̄_p, ỹ = y − ȳ_p, weighted means),
       S_d = Dᵀ w,  S_td = Dᵀ (w δt),  S_yd = Dᵀ (w ỹ),  S_dd = (D∘D)ᵀ w           (N × P each)
       s_ty(n) = Σ w δt ỹ − S_td,   s_yy(n) = Σ w ỹ² − 2 S_yd + S_dd − S_d² / Σ w,
       β(n) = clip(−s_ty / s_tt),   χ²(n) = s_yy + 2 β s_ty + β² s_tt,   s_tt = Σ w δt²,
   and the slope dχ²/dn = −2 Σ w r L' (envelope theorem) from the same products with D';
   cost O(N·J·P) in BLAS, no Fresnel evaluation per pixel;
2. the bracket is the node interval next to the best node on the side where χ² descends, the start
   the minimum of the cubic Hermite interpolant of χ² there. χ²(n) can have two minima (small m:
   the Fresnel factor is then seen only at small angles); the best node of another basin whose χ²
   is close (`second_basin`) is refined too and the lower optimum kept;
3. safeguarded Newton in z = ln(n − 1) on the exact profile: r(z) = P⊥(y − L(z)) with a fixed
   W-projection P⊥ onto the complement of {1, t}, hence dχ²/dz = −2 Σ w r L_z and
   d²χ²/dz² = 2 Σ w (P⊥ L_z)² − 2 Σ w r L_zz exactly (quadratic convergence: 1–2 evaluations per
   pixel from the Hermite start); a step leaving the bracket bisects; n stops on its bound when
   χ² descends through it; β at its bound is held by the clip of step 1;
4. covariance s² (JᵀWJ)⁻¹ for (a, β, z) at the solution, s² = χ²/(N_used − 3) for relative
   weights; σ_n = (n − 1) σ_z. Where that σ_n exceeds twice the scan's node spacing at n, the
   linearisation does not describe an n held in its bounds (σ_n ~ 1 on [1, 3]: median |error|/σ
   0.24 on simulated sandpaper); there σ² is the likelihood's second moment about the reported
   value over the bounded range, flat in n, on the scan nodes k (trapezoid weights Δn_k):
       p_k ∝ Δn_k exp(−(χ²_k − χ²_min) / (2 s²)),   σ_n² = Σ p_k (n_k − n̂)²,
       σ_β² = Σ p_k (β_k − β̂)² + s² / Σ w δt²                                               (V2)
   (β_k the profiled β at node k, the last term β's variance at fixed n; about n̂, not the
   likelihood's mean n̄, since the map reports n̂ and E(n − n̂)² = Var n + (n̄ − n̂)²: n̂ on a
   bound of a quadratic basin keeps σ_L, not √(1 − 2/π) σ_L). Where the
   linearisation is kept, χ²(n) can still hold a far basin of similar χ² beside a narrow minimum
   (simulated sandpaper at 640 x 480 and 2 MP: ~11 % of the pixels, n̂ in 1.05-1.2, linearised
   σ_n ~0.12 against errors ~0.36, no pixel within 0.6745 σ); the nodes cannot resolve the narrow
   minimum, so its Laplace form G(n) = exp(−(n − n̂)² / (2 σ_L²)) (σ_L the linearised σ_n, χ²(n̂)
   the refined minimum) is integrated exactly over the range (truncated normal moments, erf) and
   the nodes carry the remainder:
       p_k ∝ Δn_k max(0, exp(−(χ²_k − χ²_min) / (2 s²)) − G(n_k)),   plus the mass of G,
       σ_n², σ_β² as in (V2) over both, G centred on (n̂, β̂) with its linearised σ_β²      (V3)
   (where n is well determined, G is the whole likelihood and σ_n² = G's second moment about n̂
   over the range: σ_L² inside it, σ_L² too with n̂ on a bound).
Reported slope m = 1/(2√β), σ_m = 2 m³ σ_β; n and σ_n directly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from analysis.maps.scratch import buffer
from analysis.maps.solve_vh import slope_bounds_to_beta


def not_a_knot_coefficients(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Piecewise-polynomial coefficients (4, K − 1, ...) of the not-a-knot cubic spline through
    (x_k, y_k) along axis 0 (K ≥ 4), the same as `scipy.interpolate.CubicSpline(x, y).c` (to
    rounding; tests/analysis/test_map_fast_paths.py): on [x_k, x_{k+1}] the spline is
    c0 s³ + c1 s² + c2 s + c3, s = x − x_k. The slopes s_k solve the tridiagonal system

        dx_k s_{k−1} + 2 (dx_{k−1} + dx_k) s_k + dx_{k−1} s_{k+1} = 3 (dx_k δ_{k−1} + dx_{k−1} δ_k),

    δ_k = (y_{k+1} − y_k) / dx_k, with the not-a-knot end rows (a continuous third derivative at
    x_1 and x_{K−2}), by Thomas elimination (its pivots stay ≥ dx_1 here); then
    c3 = y_k, c2 = s_k, c1 = (δ_k − s_k) / dx_k − τ_k, c0 = τ_k / dx_k,
    τ_k = (s_k + s_{k+1} − 2 δ_k) / dx_k. Written out because importing scipy.interpolate costs
    ~0.5 s of CPU in every `gonio analyze --map`."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n = x.size
    if n < 4 or y.shape[0] != n:
        raise ValueError("not_a_knot_coefficients: need >= 4 nodes and one value row per node")
    dx = np.diff(x).reshape((n - 1,) + (1,) * (y.ndim - 1))
    slope = np.diff(y, axis=0) / dx
    h = dx.ravel()
    lower, diag, upper = np.zeros(n), np.zeros(n), np.zeros(n)  # row k: lower at k−1, upper at k+1
    rhs = np.empty_like(y)
    diag[1:-1] = 2.0 * (h[:-1] + h[1:])
    lower[1:-1] = h[1:]
    upper[1:-1] = h[:-1]
    rhs[1:-1] = 3.0 * (dx[1:] * slope[:-1] + dx[:-1] * slope[1:])
    d0, d1 = x[2] - x[0], x[-1] - x[-3]
    diag[0], upper[0] = h[1], d0
    rhs[0] = ((dx[0] + 2.0 * d0) * dx[1] * slope[0] + dx[0] ** 2 * slope[1]) / d0
    diag[-1], lower[-1] = h[-2], d1
    rhs[-1] = (dx[-1] ** 2 * slope[-2] + (2.0 * d1 + dx[-1]) * dx[-2] * slope[-1]) / d1
    for k in range(1, n):  # forward elimination
        f = lower[k] / diag[k - 1]
        diag[k] -= f * upper[k - 1]
        rhs[k] -= f * rhs[k - 1]
    s = np.empty_like(y)
    s[-1] = rhs[-1] / diag[-1]
    for k in range(n - 2, -1, -1):  # back substitution
        s[k] = (rhs[k] - upper[k] * s[k + 1]) / diag[k]
    tau = (s[:-1] + s[1:] - 2.0 * slope) / dx
    return np.stack([tau / dx, (slope - s[:-1]) / dx - tau, s[:-1], y[:-1]])


@dataclass
class FresnelTable:
    """L_j(n) tabulated on nodes uniform in z = ln(n − 1) (dense near n = 1, where ln[1 − f(θ, n)]
    bends sharply at grazing angles) with the not-a-knot cubic spline through them in z.

    n_grid: the nodes (n > 1, uniform in ln(n − 1)); values: (K, J). Evaluation is a gather of the
    spline's four polynomial coefficients at each pixel's interval and a Horner step, O(J·P), no
    Fresnel evaluation per pixel; dL/dn = (dL/dz) / (n − 1)."""

    n_grid: np.ndarray
    values: np.ndarray

    def __post_init__(self) -> None:
        grid = np.asarray(self.n_grid, dtype=np.float64)
        if grid.size < 4 or grid[0] <= 1.0 or np.any(np.diff(grid) <= 0):
            raise ValueError("FresnelTable: n grid must be increasing, > 1, with >= 4 nodes")
        z = np.log(grid - 1.0)
        steps = np.diff(z)
        if not np.allclose(steps, steps[0], rtol=1e-6, atol=0.0):
            raise ValueError("FresnelTable: n grid must be uniform in ln(n - 1)")
        coef = not_a_knot_coefficients(z, np.asarray(self.values, dtype=np.float64))
        self._coef = np.ascontiguousarray(coef.transpose(0, 2, 1))  # (4, J, K-1)
        # the same as (K-1, J, 4) for the compiled refine kernel, which reads one interval per pixel
        self.by_interval = np.ascontiguousarray(coef.transpose(1, 2, 0))
        self._z0 = float(z[0])
        self._h = float(steps.mean())

    @staticmethod
    def grid(n_bounds: tuple[float, float], nodes: int) -> np.ndarray:
        """Nodes uniform in ln(n − 1) over n_bounds (both > 1)."""
        lo, hi = n_bounds
        if not 1.0 < lo < hi:
            raise ValueError(f"n bounds must satisfy 1 < low < high, got {n_bounds}")
        return 1.0 + np.exp(np.linspace(np.log(lo - 1.0), np.log(hi - 1.0), nodes))

    @property
    def bounds(self) -> tuple[float, float]:
        """The n range the table covers."""
        return float(self.n_grid[0]), float(self.n_grid[-1])

    def __call__(self, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """L_j(n_p) and dL_j/dn (n_p), both (J, P), for n (P,) inside the table."""
        nm1 = np.asarray(n, dtype=np.float64) - 1.0
        val, dz, _ = self.eval_z(np.log(nm1), second=False)
        return val, dz / nm1

    def eval_z(self, z: np.ndarray, second: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """L_j, dL_j/dz and (second) d²L_j/dz² at z_p = ln(n_p − 1), each (J, P), for z (P,)
        inside the table: a gather of the interval's four coefficients per angle and pixel, a Horner step."""
        z = np.asarray(z, dtype=np.float64)
        k = np.clip(((z - self._z0) / self._h).astype(np.int64), 0, self._coef.shape[2] - 1)
        s = z - (self._z0 + k * self._h)
        c0, c1, c2, c3 = np.take(self._coef, k, axis=2)  # (4, J, P), C-contiguous (fancy indexing is not)
        # Horner in place: every temporary of (J, P) costs a pass and fresh pages
        val = c0 * s
        val += c1
        val *= s
        val += c2
        val *= s
        val += c3
        der = c0 * (1.5 * s)  # (3 c0 s + 2 c1) s + c2
        der += c1
        der *= 2.0 * s
        der += c2
        sec = None
        if second:
            sec = c0 * (3.0 * s)  # 6 c0 s + 2 c1
            sec += c1
            sec *= 2.0
        return val, der, sec


@dataclass
class BKFit:
    """Per-pixel result (arrays of shape (P,)): a = ln s, beta = 1/(4 m²), n, their σ (inf where
    undetermined), chi2, n_used angles, iterations, valid (≥ 3 angles and converged to a finite
    χ²), at_bound (β or n on a bound)."""

    a: np.ndarray
    beta: np.ndarray
    n: np.ndarray
    sigma_a: np.ndarray
    sigma_beta: np.ndarray
    sigma_n: np.ndarray
    chi2: np.ndarray
    n_used: np.ndarray
    iterations: np.ndarray
    valid: np.ndarray
    at_bound: np.ndarray


def _inverse_diag(h: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Diagonal of H⁻¹ (via the adjugate of the Jacobi-scaled matrix) and a 'determined' flag."""
    d = [np.sqrt(np.maximum(h[k], 1e-300)) for k in (0, 3, 5)]
    a01, a02, a12 = h[1] / (d[0] * d[1]), h[2] / (d[0] * d[2]), h[4] / (d[1] * d[2])
    c00 = 1.0 - a12 * a12
    c11 = 1.0 - a02 * a02
    c22 = 1.0 - a01 * a01
    det = 1.0 + 2.0 * a01 * a02 * a12 - a01 * a01 - a02 * a02 - a12 * a12
    ok = (det > 1e-12) & (h[0] > 0) & (h[3] > 0) & (h[5] > 0)
    safe = np.where(ok, det, 1.0)
    return c00 / safe / d[0] ** 2, c11 / safe / d[1] ** 2, c22 / safe / d[2] ** 2, ok


def scan_nodes(n_bounds: tuple[float, float], nodes: int) -> np.ndarray:
    """Nodes of the χ²(n) scan (step 1): `nodes` points uniform in n on [max(lo, 1.05), hi] (the
    physical range, where χ²(n) can have close minima) and nodes uniform in ln(n − 1) with the same
    spacing there below 1.05, down to lo (n → 1, where ln[1 − f] bends sharply)."""
    lo, hi = n_bounds
    if not 1.0 < lo < hi:
        raise ValueError(f"n bounds must satisfy 1 < low < high, got {n_bounds}")
    if hi <= 1.05 * (1.0 + 1e-9):  # all of the range near n = 1
        return FresnelTable.grid(n_bounds, max(int(nodes), 3))
    start = max(lo, 1.05)
    body = np.linspace(start, hi, max(int(nodes), 3))
    if start <= lo:
        return body
    dz = (body[1] - body[0]) / (start - 1.0)
    k = int(np.ceil((np.log(start - 1.0) - np.log(lo - 1.0)) / dz))
    near = 1.0 + np.exp(np.linspace(np.log(lo - 1.0), np.log(start - 1.0), k + 1))[:-1]
    return np.concatenate([near, body])


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Σ_j a_jp b_jp per pixel, (J, P) → (P,), in one pass without a (J, P) temporary."""
    return np.einsum("jp,jp->p", a, b)


class _Pixels:
    """The angle-only part of the profile (step 1) for a set of pixels: weighted means and centred
    t, y, which do not depend on n. Arrays (J, P) or (P,)."""

    def __init__(self, y: np.ndarray, w: np.ndarray, t: np.ndarray) -> None:
        self.w = w
        self.s0 = w.sum(axis=0)
        self.safe0 = np.where(self.s0 > 0, self.s0, 1.0)
        self.tbar = np.einsum("j,jp->p", t[:, 0], w) / self.safe0
        self.ybar = _dot(w, y) / self.safe0
        self.dt = t - self.tbar
        self.yc = np.where(w > 0, y - self.ybar, 0.0)
        self.wdt = w * self.dt
        self.stt = _dot(self.wdt, self.dt)
        self.safe_tt = np.where(self.stt > 0, self.stt, 1.0)
        self.sty0 = _dot(self.wdt, self.yc)

    def take(self, sel: np.ndarray) -> _Pixels:
        """The same quantities for the pixel columns sel (index array), C-contiguous (np.take:
        fancy indexing of the last axis would leave strided arrays and slow every later pass)."""
        out = object.__new__(_Pixels)
        for name, val in vars(self).items():
            setattr(out, name, np.take(val, sel, axis=-1))
        return out


# Columns per BLAS call in the scan: OpenBLAS runs products this small on the calling thread; one
# large product would start its own thread pool inside each worker thread, and the two
# oversubscribe the cores (measured: 2.4x the CPU time of the 2 MP map).
_BLAS_COLS = 256


def _matmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b computed in column blocks of b (see _BLAS_COLS)."""
    out = np.empty((a.shape[0], b.shape[1]))
    for s in range(0, b.shape[1], _BLAS_COLS):
        np.matmul(a, b[:, s : s + _BLAS_COLS], out=out[:, s : s + _BLAS_COLS])
    return out


def _scan(
    px: _Pixels, table: FresnelTable, bb: tuple[float, float], z: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Profile χ²(n) and its derivative g = dχ²/dz at the scan nodes n = 1 + e^z for all pixels,
    both (N, P): matrix products of the angle-only tables L_j(n_k), L'_j(n_k) with per-pixel arrays
    (module docstring, step 1; g by the envelope theorem, g = −2 (n − 1) Σ w r L'), and the
    profiled β(n) at the nodes (N, P)."""
    nodes = 1.0 + np.exp(z)
    lv, dv = table(nodes)
    lk, dk = np.ascontiguousarray(lv.T), np.ascontiguousarray(dv.T)  # (N, J)
    k = lk.shape[0]
    w = px.w
    wyc = w * px.yc
    s_w = _matmul(np.concatenate([lk, lk * lk, dk, lk * dk]), w)  # Σ w L, Σ w L², Σ w L', Σ w L L'
    s_y = _matmul(np.concatenate([lk, dk]), wyc)  # Σ w ỹ L, Σ w ỹ L'
    s_t = _matmul(np.concatenate([lk, dk]), px.wdt)  # Σ w δt L, Σ w δt L'
    s_d, s_dd, s_p, s_dp = s_w[:k], s_w[k : 2 * k], s_w[2 * k : 3 * k], s_w[3 * k :]
    # (N, P) algebra in place in the product buffers (each temporary costs a pass and fresh pages)
    sty = np.subtract(px.sty0, s_t[:k], out=s_t[:k])  # Σ w δt (ỹ − L)
    lbar = s_d / px.safe0
    syy = s_dd  # Σ w ỹ² − 2 Σ w ỹ L + Σ w L² − (Σ w L)² / Σ w
    syy -= s_y[:k]
    syy -= s_y[:k]
    syy += _dot(wyc, px.yc)
    syy -= np.multiply(s_d, lbar, out=s_d)
    beta = np.divide(sty, px.safe_tt)
    np.negative(beta, out=beta)
    np.clip(beta, bb[0], bb[1], out=beta)
    chi2 = beta * px.stt
    chi2 += sty
    chi2 += sty
    chi2 *= beta
    chi2 += syy
    g = s_y[k:]  # Σ w r L' = Σ w ỹ L' − Σ w L L' + L̄ Σ w L' + β Σ w δt L'
    g -= s_dp
    g += np.multiply(s_p, lbar, out=s_p)
    g += np.multiply(s_t[k:], beta, out=s_t[k:])
    g *= -2.0 * (nodes - 1.0)[:, None]
    return chi2, g, beta


def _scan_starts_compiled(
    y: np.ndarray,
    w: np.ndarray,
    t: np.ndarray,
    table: FresnelTable,
    bb: tuple[float, float],
    z: np.ndarray,
    rel: float,
) -> tuple[np.ndarray, ...]:
    """`_scan` and `_starts` by the compiled per-pixel kernel: (χ², β at the nodes (N, P), then the
    seven (P,) arrays of `_starts`)."""
    from analysis.maps.kernels_compiled import kernels

    scan_starts = kernels().scan_starts

    nodes = 1.0 + np.exp(z)
    lv, dv = table(nodes)
    lk, dk = np.ascontiguousarray(lv.T), np.ascontiguousarray(dv.T)
    n_nodes, p = z.size, y.shape[1]
    # per-thread buffers (`analysis.maps.scratch`): the caller uses them before its next fit only
    chi2, beta = buffer("scan_chi2", (n_nodes, p)), buffer("scan_beta", (n_nodes, p))
    starts = buffer("scan_starts", (6, p))
    second = buffer("scan_second", (p,), np.int64)
    scan_starts(
        np.ascontiguousarray(y),
        np.ascontiguousarray(w),
        np.ascontiguousarray(t, dtype=np.float64),
        lk,
        dk,
        nodes,
        np.ascontiguousarray(z, dtype=np.float64),
        float(bb[0]),
        float(bb[1]),
        float(rel),
        chi2,
        beta,
        starts,
        second,
    )
    return chi2, beta, starts[0], starts[1], starts[2], second, starts[3], starts[4], starts[5]


def _refine_compiled(
    y: np.ndarray,
    w: np.ndarray,
    t: np.ndarray,
    table: FresnelTable,
    bb: tuple[float, float],
    cols: np.ndarray,
    z: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    z_bounds: tuple[float, float],
    xtol: float,
    max_iter: int,
) -> tuple[np.ndarray, ...]:
    """`_refine` by the compiled per-pixel kernel for the pixel columns cols: its (12, M) output
    (z, a, β, χ², the 6 entries of JᵀWJ, Σ w (t − t̄)² and the number of angles with w > 0, which
    the kernel has at hand: no more passes over w for them) and the iterations (M,), in this
    thread's scratch buffers (`analysis.maps.scratch`: used by `_finish_compiled` before the
    next fit)."""
    from analysis.maps.kernels_compiled import kernels

    refine = kernels().refine

    m = cols.size
    out = buffer("refine_out", (12, m))
    iters = buffer("refine_iters", (m,), np.int64)
    iters.fill(0)
    refine(
        np.ascontiguousarray(y),
        np.ascontiguousarray(w),
        np.ascontiguousarray(t, dtype=np.float64),
        table.by_interval,
        table._z0,
        table._h,
        float(bb[0]),
        float(bb[1]),
        float(z_bounds[0]),
        float(z_bounds[1]),
        float(xtol),
        int(max_iter),
        np.ascontiguousarray(cols, dtype=np.int64),
        np.ascontiguousarray(z, dtype=np.float64),
        np.ascontiguousarray(lo, dtype=np.float64),
        np.ascontiguousarray(hi, dtype=np.float64),
        out,
        iters,
    )
    return out, iters


def _finish_compiled(
    ref: np.ndarray,
    iters: np.ndarray,
    alt: np.ndarray,
    chi2_k: np.ndarray,
    beta_k: np.ndarray,
    zg: np.ndarray,
    bb: tuple[float, float],
    nb: tuple[float, float],
    eps_b: float,
    eps_n: float,
    absolute_weights: bool,
) -> BKFit:
    """Step 4 (the lower start, covariance, Eqs. V2-V3, σ, flags) by the compiled `finish` kernel:
    the numpy code after `_refine` in `fit_corrected_bk`, in one pass per pixel."""
    from analysis.maps.kernels_compiled import kernels

    p = chi2_k.shape[1]
    nodes = 1.0 + np.exp(zg)
    res = np.empty((11, p))
    kernels().finish(
        ref,
        iters,
        np.ascontiguousarray(alt, dtype=np.int64),
        chi2_k,
        beta_k,
        nodes,
        trapezoid_weights(nodes),
        np.gradient(nodes),
        float(bb[0]),
        float(bb[1]),
        float(nb[0]),
        float(nb[1]),
        float(eps_b),
        float(eps_n),
        int(bool(absolute_weights)),
        res,
    )
    a, beta, n, sa, sb, sn, chi2 = res[:7]
    return BKFit(a, beta, n, sa, sb, sn, chi2, res[7].astype(np.int64), res[8].astype(np.int64),
                 res[9] > 0.5, res[10] > 0.5)


def trapezoid_weights(nodes: np.ndarray) -> np.ndarray:
    """The trapezoid rule's weights Δn_k on the scan nodes (Eqs. V2-V3): (n_{k+1} − n_{k−1}) / 2
    inside, half the end interval at either end (np.gradient's full end interval weighted a bound
    twice: σ_n of a resolved quadratic basin with n̂ on the bound 3 % small)."""
    dn = np.gradient(np.asarray(nodes, dtype=np.float64))
    dn[[0, -1]] *= 0.5
    return dn


def _marginal_var(
    chi2: np.ndarray,
    beta: np.ndarray,
    nodes: np.ndarray,
    s2: np.ndarray,
    var_beta_n: np.ndarray,
    n_hat: np.ndarray,
    var_local: np.ndarray,
    chi2_hat: np.ndarray,
    beta_hat: np.ndarray,
    var_local_b: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """σ_n² and σ_β²: the second moments about the reported (n_hat, beta_hat) of the likelihood
    exp(−χ²(n) / (2 s²)) over n ∈ [n_lo, n_hi] (flat in n) on the scan nodes (trapezoid weights
    Δn_k): Eq. V2 where var_local ≤ 0, Eq. V3 (the local basin's Laplace term, integrated exactly,
    plus the nodes' remainder) where var_local > 0 is the linearised Var(n). σ_β² adds the
    conditional variance s² / s_tt (var_beta_n) at every node and the linearised var_local_b in the
    local term. (P,) each; about (n_hat, beta_hat), not the likelihood's mean, because the map
    reports n_hat and E(n − n_hat)² = Var n + (n̄ − n_hat)²."""
    local = var_local > 0
    vl = np.where(local, var_local, 1.0)
    c0 = chi2.min(axis=0)
    c0 = np.where(local, np.minimum(c0, chi2_hat), c0)
    scale = -0.5 / np.where(s2 > 0, s2, 1.0)
    g0 = np.where(local, np.exp(np.maximum((chi2_hat - c0) * scale, -700.0)), 0.0)
    x = nodes[:, None] - n_hat  # (N, P)
    q = np.exp(np.maximum((chi2 - c0) * scale, -700.0))
    q = np.where(local, np.maximum(q - g0 * np.exp(-0.5 * x * x / vl), 0.0), q)
    q *= trapezoid_weights(nodes)[:, None]
    y = beta - beta_hat
    sig = np.sqrt(vl)
    a, b = (nodes[0] - n_hat) / sig, (nodes[-1] - n_hat) / sig
    erf = np.frompyfunc(math.erf, 1, 1)  # the specification: no scipy on the map path
    z = (0.5 * (erf(b / math.sqrt(2.0)) - erf(a / math.sqrt(2.0)))).astype(np.float64)
    has = local & (z > 0)
    zs = np.where(has, z, 1.0)
    pa, pb = np.exp(-0.5 * a * a) / math.sqrt(2.0 * math.pi), np.exp(-0.5 * b * b) / math.sqrt(2.0 * math.pi)
    mass = np.where(has, sig * math.sqrt(2.0 * math.pi) * z * g0, 0.0)
    tot = mass + q.sum(axis=0)
    snn = mass * vl * (1.0 + (a * pa - b * pb) / zs) + np.einsum("kp,kp,kp->p", q, x, x)
    sbb = mass * var_local_b + np.einsum("kp,kp,kp->p", q, y, y) + q.sum(axis=0) * var_beta_n
    none = tot <= 0
    safe = np.where(none, 1.0, tot)
    # second moments about the reported (n_hat, beta_hat), not about the likelihood's mean: the map
    # reports n_hat, and E(n − n_hat)² = Var n + (n̄ − n_hat)² (n_hat on a bound: σ_L, not
    # √(1 − 2/π) σ_L)
    var_n = np.where(none, np.maximum(var_local, 0.0), snn / safe)
    var_b = np.where(none, var_local_b, sbb / safe)
    return var_n, var_b


def _starts(chi2: np.ndarray, g: np.ndarray, z: np.ndarray, rel: float) -> tuple[np.ndarray, ...]:
    """Per pixel: the bracket [z_k, z_{k+1}] or [z_{k-1}, z_k] next to the best node k on the side
    where χ² descends (sign of g at z_k; the node itself at a bound it descends towards), the start
    at the minimum of the cubic Hermite interpolant of χ² (values and slopes at both ends) in it,
    and the same for a second start (the best node of another basin, flag -1 if none) where its χ²
    exceeds the best by ≤ rel · (χ²_best + 0.2 · the χ² range of the scan): the node values only
    sample each basin, so a basin whose node is slightly higher can still hold the lower minimum
    (and on noiseless data every basin's χ² is near rounding)."""
    n_nodes = z.size
    cols = np.arange(chi2.shape[1])
    best = np.argmin(chi2, axis=0)

    def bracket(k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        up = g[k, cols] < 0  # descends towards larger z
        k0 = np.where(up, k, k - 1)
        edge = (k0 < 0) | (k0 > n_nodes - 2)
        k0 = np.clip(k0, 0, n_nodes - 2)
        za, zb = z[k0], z[k0 + 1]
        h = zb - za
        fa, fb = chi2[k0, cols], chi2[k0 + 1, cols]
        ga, gb = g[k0, cols] * h, g[k0 + 1, cols] * h
        ok = (ga < 0) & (gb > 0) & ~edge
        # p'(s) = A s² + B s + C on s ∈ [0, 1]; the root with p'' > 0, in the stable form
        qa = 6.0 * (fa - fb) + 3.0 * (ga + gb)
        qb = 6.0 * (fb - fa) - 4.0 * ga - 2.0 * gb
        disc = qb * qb - 4.0 * qa * ga
        den = -qb - np.sqrt(np.maximum(disc, 0.0))
        herm = ok & (disc >= 0) & (den < 0)
        lin = -ga / np.where(ok, gb - ga, 1.0)
        s = np.where(herm, 2.0 * ga / np.where(herm, den, 1.0), lin)
        zs = np.where(ok, za + np.clip(s, 0.0, 1.0) * h, z[k])
        return zs, np.where(edge, z[k], za), np.where(edge, z[k], zb)

    zs, lo, hi = bracket(best)
    # local minima of the node sequence at least two nodes away from the best one
    local = np.ones(chi2.shape, dtype=bool)
    local[1:] &= chi2[1:] <= chi2[:-1]
    local[:-1] &= chi2[:-1] <= chi2[1:]
    rows = np.arange(n_nodes)[:, None]
    local &= (rows < best - 1) | (rows > best + 1)
    cand = np.where(local, chi2, np.inf)
    second = np.argmin(cand, axis=0)
    c_best = chi2[best, cols]
    spread = np.max(chi2, axis=0) - c_best
    near = cand[second, cols] <= c_best + rel * (np.abs(c_best) + 0.2 * spread)
    z2, lo2, hi2 = bracket(second)
    return zs, lo, hi, np.where(near, second, -1), z2, lo2, hi2


@dataclass
class _Profile:
    """The exact profile at z per pixel (a, β closed form, β clipped): residual r and dL/dz
    (J, P); g = dχ²/dz; hess = d²χ²/dz²; the z-derivatives of a and β; χ²; jtj: the 6 unique
    entries of JᵀWJ for the parameters (a, β, z), J = [1, −t_j, dL_j/dz]."""

    a: np.ndarray
    beta: np.ndarray
    r: np.ndarray
    lz: np.ndarray
    g: np.ndarray
    hess: np.ndarray
    da: np.ndarray
    dbeta: np.ndarray
    chi2: np.ndarray
    jtj: tuple[np.ndarray, ...]


def _profile_at(px: _Pixels, table: FresnelTable, bb: tuple[float, float], z: np.ndarray) -> _Profile:
    """Profile quantities at z (module docstring, step 3). Because the basis {1, t} of the linear
    parameters does not depend on n, r(z) = P⊥ (y − L(z)) with a fixed W-projection P⊥, so
    dχ²/dz = −2 Σ w r L_z and d²χ²/dz² = 2 Σ w (P⊥ L_z)² − 2 Σ w r L_zz exactly."""
    lval, lz, lzz = table.eval_z(z)
    w = px.w
    dot = _dot
    lbar = dot(w, lval) / px.safe0
    sty = px.sty0 - dot(px.wdt, lval)
    raw = -sty / px.safe_tt
    beta = np.clip(raw, bb[0], bb[1])
    free_b = raw == beta
    r = np.subtract(px.yc, lval, out=lval)  # lval is not needed any more
    r += lbar
    r += beta * px.dt
    a = px.ybar - lbar + beta * px.tbar
    wr = w * r
    g = -2.0 * dot(wr, lz)
    slz = dot(w, lz) / px.safe0
    stlz = dot(px.wdt, lz)
    dbeta = np.where(free_b, stlz / px.safe_tt, 0.0)
    sll = np.einsum("jp,jp,jp->p", w, lz, lz)
    gn = sll - slz * slz * px.s0 - dbeta * stlz
    hess = 2.0 * (np.maximum(gn, 0.0) - dot(wr, lzz))
    da = -slz + dbeta * px.tbar
    s0, tb = px.s0, px.tbar
    jtj = (s0, -s0 * tb, slz * s0, px.stt + s0 * tb * tb, -(stlz + tb * slz * s0), sll)
    chi2 = dot(wr, r)
    return _Profile(a, beta, r, lz, g, hess, da, dbeta, chi2, jtj)


def _refine(
    px: _Pixels,
    table: FresnelTable,
    bb: tuple[float, float],
    z: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    z_bounds: tuple[float, float],
    xtol: float,
    max_iter: int,
) -> tuple[np.ndarray, ...]:
    """Safeguarded Newton on g(z) = dχ²/dz = 0 inside [lo, hi] with the exact d²χ²/dz²
    (module docstring, step 3): a step leaving the bracket, or a non-positive curvature, bisects;
    at a global bound the iterate stops there. A pixel stops when its Newton step is ≤ xtol (its
    last step is then applied to a and β to first order: the error is second order in the step).
    Returns z, a, β, χ², the (6, P) entries of JᵀWJ (at the last evaluated point) and the
    iterations per pixel."""
    p = z.size
    z_out, a_out, b_out, c_out = z.copy(), np.zeros(p), np.zeros(p), np.zeros(p)
    h_out = np.zeros((6, p))
    iters = np.zeros(p, dtype=np.int64)
    idx = np.arange(p)
    live = np.ones(p, dtype=bool)
    zc, lo, hi = z.copy(), lo.copy(), hi.copy()
    sub = px
    for it in range(max_iter):
        if idx.size == 0:
            break
        pr = _profile_at(sub, table, bb, zc)
        g = pr.g
        lo = np.where(g <= 0, np.maximum(lo, zc), lo)
        hi = np.where(g >= 0, np.minimum(hi, zc), hi)
        curved = pr.hess > 0
        newton = zc - g / np.where(curved, pr.hess, 1.0)
        at_lo, at_hi = lo <= z_bounds[0], hi >= z_bounds[1]
        cand = np.where(at_lo, np.maximum(newton, z_bounds[0]), newton)
        cand = np.where(at_hi, np.minimum(cand, z_bounds[1]), cand)
        inside = curved & ((cand > lo) | at_lo) & ((cand < hi) | at_hi)
        cand = np.clip(np.where(inside, cand, 0.5 * (lo + hi)), z_bounds[0], z_bounds[1])
        step = cand - zc
        iters[idx[live]] = it + 1
        last = it == max_iter - 1
        done = live & ((np.abs(step) <= xtol * (1.0 + np.abs(zc))) | (g == 0) | (hi - lo <= xtol) | last)
        if done.any():
            k = idx[done]
            # first-order update of the linear parameters over the (tiny) last step
            s = np.where(inside[done], step[done], 0.0)
            z_out[k] = zc[done] + s
            a_out[k] = pr.a[done] + pr.da[done] * s
            b_out[k] = np.clip(pr.beta[done] + pr.dbeta[done] * s, bb[0], bb[1])
            c_out[k] = np.maximum(pr.chi2[done] + 0.5 * g[done] * s, 0.0)
            h_out[:, k] = np.stack(pr.jtj)[:, done]
            live &= ~done
        zc = cand
        # compact the working set once a quarter of it has converged (copies cost a pass each)
        if live.sum() < 0.75 * live.size:
            keep = np.flatnonzero(live)
            idx, zc, lo, hi, live = idx[keep], zc[keep], lo[keep], hi[keep], live[keep]
            sub = sub.take(keep)
    return z_out, a_out, b_out, c_out, h_out, iters


def fit_corrected_bk(
    log_i: np.ndarray,
    w: np.ndarray,
    t: np.ndarray,
    table: FresnelTable,
    slope_bounds: tuple[float, float] = (0.01, 10.0),
    n_bounds: tuple[float, float] | None = None,
    absolute_weights: bool = False,
    xtol: float = 1e-4,
    max_iter: int = 30,
    k_coarse: int = 24,
    second_basin: float = 0.05,
    compiled: bool = True,
    masked: bool = False,
) -> BKFit:
    """Fit ln I (J, P) = a − β t_j + L_j(n) with weights w (J, P) per pixel (module docstring).

    k_coarse: nodes of the χ²(n) scan; xtol: stop when the step in z = ln(n − 1) is
    ≤ xtol (1 + |z|); max_iter: profile evaluations at most; second_basin: a second local minimum
    of the scan within this relative χ² of the best is refined too and the lower one kept;
    compiled: steps 1-4 by the compiled kernels (`analysis.maps.scan_kernel`, compiled ahead of time
    by `analysis.maps.kernels_compiled`), else by the numpy specification (`_scan`, `_starts`,
    `_refine`, `_marginal_var`; same results to rounding); masked: log_i is float64 and already 0
    where w = 0 (`roughness_map`'s compiled weights), so it is used as it is, without a masked copy."""
    w = np.asarray(w, dtype=np.float64)
    y = np.asarray(log_i, dtype=np.float64)
    if not masked:
        y = np.where(w > 0, y, 0.0)
    tt = np.asarray(t, dtype=np.float64)[:, None]
    p = y.shape[1]
    bb = slope_bounds_to_beta(slope_bounds)
    nb = (
        table.bounds
        if n_bounds is None
        else (max(n_bounds[0], table.bounds[0]), min(n_bounds[1], table.bounds[1]))
    )
    if not nb[0] < nb[1]:
        raise ValueError(f"n bounds {n_bounds} do not overlap the tabulated range {table.bounds}")
    eps_b, eps_n = 1e-9 * (bb[1] - bb[0]), 1e-9 * (nb[1] - nb[0])
    px = None if compiled else _Pixels(y, w, tt)
    zg = np.log(scan_nodes(nb, k_coarse) - 1.0)
    zb = (float(zg[0]), float(zg[-1]))
    if compiled:
        chi2_k, beta_k, z0, lo, hi, second, z2, lo2, hi2 = _scan_starts_compiled(
            y, w, tt[:, 0], table, bb, zg, second_basin
        )
    else:
        chi2_k, g_k, beta_k = _scan(px, table, bb, zg)
        z0, lo, hi, second, z2, lo2, hi2 = _starts(chi2_k, g_k, zg, second_basin)
    alt = np.flatnonzero(second >= 0)
    # one working set for both starts: a second loop would pay the per-iteration overhead again
    starts = (np.concatenate([z0, z2[alt]]), np.concatenate([lo, lo2[alt]]), np.concatenate([hi, hi2[alt]]))
    if compiled:
        cols = np.concatenate([np.arange(p), alt])
        ref, it_all = _refine_compiled(y, w, tt[:, 0], table, bb, cols, *starts, zb, xtol, max_iter)
        return _finish_compiled(ref, it_all, alt, chi2_k, beta_k, zg, bb, nb, eps_b, eps_n, absolute_weights)
    both = px.take(np.concatenate([np.arange(p), alt])) if alt.size else px
    z_all, a_all, b_all, c_all, h_all, it_all = _refine(both, table, bb, *starts, zb, xtol, max_iter)
    n_used = np.count_nonzero(w > 0, axis=0)
    if alt.size:  # both starts' iterations, whichever is picked
        it_all[alt] += it_all[p:]
        it_all[p:] = it_all[alt]
    pick = np.arange(p)
    if alt.size:
        better = c_all[p:] < c_all[alt]
        pick[alt[better]] = p + np.flatnonzero(better)
    n = np.clip(1.0 + np.exp(z_all[pick]), *nb)
    a, beta, chi2, iters = a_all[pick], b_all[pick], c_all[pick], it_all[pick]
    ia, ib, iz, determined = _inverse_diag(tuple(h_all[:, pick]))
    inn = iz * (n - 1.0) ** 2  # σ_n = (n − 1) σ_z
    dof = n_used - 3
    if absolute_weights:
        s2 = np.ones(p)
    else:
        determined = determined & (dof > 0)
        s2 = chi2 / np.where(dof > 0, dof, 1)
    var = [s2 * v for v in (ia, ib, inn)]
    # n not resolved by the scan nodes' likelihood (linearised σ_n wider than the node spacing):
    # the marginal variances over the bounded n range (Eq. V2) instead of the linearisation
    nodes = 1.0 + np.exp(zg)
    wide = determined & (np.sqrt(np.maximum(var[2], 0.0)) > 2.0 * np.interp(n, nodes, np.gradient(nodes)))
    # every determined pixel: the variances of the likelihood over the whole bounded n range, with
    # the local basin's Laplace term where the linearisation is kept (Eq. V3): a narrow minimum
    # beside a far basin of similar χ² keeps a linearised σ_n far below its error otherwise. An
    # exact fit (χ² = 0: s² and the linearised variances 0) keeps them: its likelihood is a point
    k = np.flatnonzero(determined & (var[2] > 0))
    if k.size:
        stt = px.stt[k]
        vbn = s2[k] / np.where(stt > 0, stt, 1.0)
        local = np.where(wide[k], 0.0, var[2][k])
        extra = (n[k], local, chi2[k], beta[k], var[1][k])
        vn, vb = _marginal_var(chi2_k[:, k], beta_k[:, k], nodes, s2[k], vbn, *extra)
        var[1][k], var[2][k] = vb, vn
    sig = [np.where(determined, np.sqrt(np.maximum(v, 0.0)), np.inf) for v in var]
    valid = (n_used >= 3) & np.isfinite(chi2)
    at_bound = valid & (
        (beta <= bb[0] + eps_b) | (beta >= bb[1] - eps_b) | (n <= nb[0] + eps_n) | (n >= nb[1] - eps_n)
    )
    return BKFit(a, beta, n, sig[0], sig[1], sig[2], chi2, n_used, iters, valid, at_bound)

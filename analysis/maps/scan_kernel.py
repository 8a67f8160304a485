"""Compiled (numba) per-pixel χ²(n) scan and starts of `solve_corrected_bk` (steps 1-2 of its
module docstring), one pass over each pixel's angles per scan node instead of ~20 passes of
(nodes × pixels) array algebra. The numpy path (`_scan`, `_starts`) is the specification: the
kernel computes the same quantities per pixel, only the sums run in a different order than BLAS
and the scan pairs two of the specification's sums where only their difference is used
(agreement to rounding, tests/analysis/test_map_solvers.py). The Newton refinement (`refine`,
step 3), the weights (`entry_weights`) and step 4 (`finish`: the lower of two starts, the
covariance, Eqs. V2-V3 through `_marginal_buf`, σ and flags) are per-pixel kernels of the numpy
code they replace, the same operations in the same order, except that the exponentials of Eqs.
V2-V3 are `analysis.models.vexp.vexp`'s (within 4e-16 of math.exp: one vector call per pixel instead
of ~30 scalar libm calls). Each kernel reads a block's or a pixel's weights once into a contiguous
buffer: the rows of the (J, P) inputs are P elements apart. The solver calls these functions
compiled ahead of time (`analysis.maps.kernels_compiled`: no numba import in a command); this
module, numba's JIT of the same functions with its disk cache (``cache=True``), is what they are
compiled from and the fallback where they cannot be built.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from analysis.models.vexp import vexp


@njit(cache=True, nogil=True, error_model="numpy")
def _bracket(
    chi2: np.ndarray, g: np.ndarray, z: np.ndarray, k: int, p: int, q: int
) -> tuple[float, float, float]:
    """`_starts.bracket` for node k of pixel p (column q of g): (start, lo, hi)."""
    n_nodes = z.size
    up = g[k, q] < 0.0
    k0 = k if up else k - 1
    edge = k0 < 0 or k0 > n_nodes - 2
    k0 = min(max(k0, 0), n_nodes - 2)
    za, zb = z[k0], z[k0 + 1]
    h = zb - za
    fa, fb = chi2[k0, p], chi2[k0 + 1, p]
    ga, gb = g[k0, q] * h, g[k0 + 1, q] * h
    ok = ga < 0.0 and gb > 0.0 and not edge
    qa = 6.0 * (fa - fb) + 3.0 * (ga + gb)
    qb = 6.0 * (fb - fa) - 4.0 * ga - 2.0 * gb
    disc = qb * qb - 4.0 * qa * ga
    den = -qb - math.sqrt(max(disc, 0.0))
    herm = ok and disc >= 0.0 and den < 0.0
    lin = -ga / (gb - ga if ok else 1.0)
    s = 2.0 * ga / den if herm else lin
    zs = za + min(max(s, 0.0), 1.0) * h if ok else z[k]
    lo = z[k] if edge else za
    hi = z[k] if edge else zb
    return zs, lo, hi


@njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract", "reassoc"})
def scan_starts(
    y: np.ndarray,
    w: np.ndarray,
    t: np.ndarray,
    lk: np.ndarray,
    dk: np.ndarray,
    nodes: np.ndarray,
    z: np.ndarray,
    b_lo: float,
    b_hi: float,
    rel: float,
    chi2: np.ndarray,
    beta: np.ndarray,
    starts: np.ndarray,
    second: np.ndarray,
) -> None:
    """Steps 1-2 for every pixel. y, w: (J, P) (y = 0 where w = 0); t: (J,); lk, dk: L_j(n_k) and
    dL_j/dn(n_k), (N, J); nodes, z: n_k and ln(n_k − 1). Fills chi2, beta (N, P): the profile
    χ² and β at the nodes; starts (6, P): z0, lo, hi, z2, lo2, hi2; second (P,): the second
    basin's node or −1. dχ²/dz at the nodes lives in a block-sized scratch (only the starts read it)."""
    n_ang, n_pix = y.shape
    n_nodes = z.size
    blk = 64  # pixels per block: the inner loops run over contiguous pixels (SIMD), in L1
    s0 = np.empty(blk)
    tbar = np.empty(blk)
    ybar = np.empty(blk)
    stt = np.empty(blk)
    sty0 = np.empty(blk)
    syy0 = np.empty(blk)
    yc = np.empty((n_ang, blk))
    wdt = np.empty((n_ang, blk))
    acc = np.empty((6, blk))
    g = np.empty((n_nodes, blk))
    wb = np.empty((n_ang, blk))  # the block's weights, contiguous (rows of w are P apart: L1 set conflicts)
    for p0 in range(0, n_pix, blk):
        nb = min(blk, n_pix - p0)
        for q in range(nb):
            s0[q] = 0.0
            tbar[q] = 0.0
            ybar[q] = 0.0
            stt[q] = 0.0
            sty0[q] = 0.0
            syy0[q] = 0.0
        for j in range(n_ang):
            tj = t[j]
            for q in range(nb):
                wj = w[j, p0 + q]
                s0[q] += wj
                tbar[q] += wj * tj
                ybar[q] += wj * y[j, p0 + q]
        for q in range(nb):
            safe0 = s0[q] if s0[q] > 0.0 else 1.0
            tbar[q] /= safe0
            ybar[q] /= safe0
        for j in range(n_ang):
            tj = t[j]
            for q in range(nb):
                wj = w[j, p0 + q]
                wb[j, q] = wj
                dt = tj - tbar[q]
                c = y[j, p0 + q] - ybar[q] if wj > 0.0 else 0.0
                yc[j, q] = c
                wdt[j, q] = wj * dt
                stt[q] += wj * dt * dt
                sty0[q] += wj * dt * c
                syy0[q] += wj * c * c
        for k in range(n_nodes):
            for a in range(6):
                for q in range(nb):
                    acc[a, q] = 0.0
            # six sums per pixel (the numpy specification's eight, paired where they are only
            # used together): Σ w L, Σ w L (L − 2 ỹ), Σ w L', Σ w L' (ỹ − L), Σ w δt L, Σ w δt L'
            for j in range(n_ang):
                lv = lk[k, j]
                dv = dk[k, j]
                for q in range(nb):
                    wj = wb[j, q]
                    wl = wj * lv
                    c = yc[j, q]
                    wd = wdt[j, q]
                    wdv = wj * dv
                    acc[0, q] += wl
                    acc[1, q] += wl * (lv - 2.0 * c)
                    acc[2, q] += wdv
                    acc[3, q] += wdv * (c - lv)
                    acc[4, q] += wd * lv
                    acc[5, q] += wd * dv
            two_nm1 = -2.0 * (nodes[k] - 1.0)
            for q in range(nb):
                safe0 = s0[q] if s0[q] > 0.0 else 1.0
                safe_tt = stt[q] if stt[q] > 0.0 else 1.0
                sty = sty0[q] - acc[4, q]
                lbar = acc[0, q] / safe0
                syy = acc[1, q] + syy0[q] - acc[0, q] * lbar
                b = min(max(-sty / safe_tt, b_lo), b_hi)
                beta[k, p0 + q] = b
                chi2[k, p0 + q] = (b * stt[q] + 2.0 * sty) * b + syy
                g[k, q] = two_nm1 * (acc[3, q] + acc[2, q] * lbar + b * acc[5, q])
        for q in range(nb):
            _starts_of(chi2, g, z, rel, p0 + q, q, starts, second)


@njit(cache=True, nogil=True, error_model="numpy")
def _starts_of(
    chi2: np.ndarray,
    g: np.ndarray,
    z: np.ndarray,
    rel: float,
    p: int,
    q: int,
    starts: np.ndarray,
    second: np.ndarray,
) -> None:
    """`_starts` for pixel p, column q of g (module docstring of solve_corrected_bk, step 2)."""
    n_nodes = z.size
    best = 0
    c_best = chi2[0, p]
    c_max = chi2[0, p]
    for k in range(1, n_nodes):
        c = chi2[k, p]
        if c < c_best:
            best = k
            c_best = c
        if c > c_max:
            c_max = c
    starts[0, p], starts[1, p], starts[2, p] = _bracket(chi2, g, z, best, p, q)
    # the lowest local minimum of the node sequence at least two nodes away from the best one
    alt = -1
    c_alt = np.inf
    for k in range(n_nodes):
        if best - 1 <= k <= best + 1:
            continue
        c = chi2[k, p]
        if k > 0 and c > chi2[k - 1, p]:
            continue
        if k < n_nodes - 1 and c > chi2[k + 1, p]:
            continue
        if c < c_alt:
            alt = k
            c_alt = c
    near = alt >= 0 and c_alt <= c_best + rel * (abs(c_best) + 0.2 * (c_max - c_best))
    second[p] = alt if near else -1
    kb = alt if alt >= 0 else 0
    starts[3, p], starts[4, p], starts[5, p] = _bracket(chi2, g, z, kb, p, q)


@njit(cache=True, nogil=True, error_model="numpy")
def refine(
    y: np.ndarray,
    w: np.ndarray,
    t: np.ndarray,
    coef: np.ndarray,
    z_first: float,
    z_step: float,
    b_lo: float,
    b_hi: float,
    z_lo: float,
    z_hi: float,
    xtol: float,
    max_iter: int,
    cols: np.ndarray,
    z_start: np.ndarray,
    lo_start: np.ndarray,
    hi_start: np.ndarray,
    out: np.ndarray,
    iters: np.ndarray,
) -> None:
    """`_refine` of solve_corrected_bk (step 3) pixel by pixel: safeguarded Newton in z = ln(n − 1)
    on the exact profile, for the pixel columns `cols` of y, w (J, P) from the starts and brackets
    given (M,). coef: the FresnelTable spline coefficients as (K − 1, J, 4) (`FresnelTable.
    by_interval`: one interval's coefficients of every angle in ~9 cache lines, not 72) on nodes
    z_first + k z_step. Fills out (12, M): z, a, β, χ², the 6 entries of JᵀWJ, Σ w (t − t̄)² and the
    number of angles with w > 0; iters (M,)."""
    n_ang = y.shape[0]
    n_int = coef.shape[0]
    lval = np.empty(n_ang)
    lz = np.empty(n_ang)
    lzz = np.empty(n_ang)
    # the pixel's weights, centred t and y, read once (the rows of w and y are P apart; every
    # iteration read them again)
    wp = np.empty(n_ang)
    dtp = np.empty(n_ang)
    cp = np.empty(n_ang)
    for m in range(cols.size):
        p = cols[m]
        for j in range(n_ang):
            wp[j] = w[j, p]
            cp[j] = y[j, p]
        s0 = 0.0
        st = 0.0
        sy = 0.0
        used = 0
        for j in range(n_ang):
            s0 += wp[j]
            st += wp[j] * t[j]
            sy += wp[j] * cp[j]
            if wp[j] > 0.0:
                used += 1
        safe0 = s0 if s0 > 0.0 else 1.0
        tb = st / safe0
        yb = sy / safe0
        stt = 0.0
        sty0 = 0.0
        for j in range(n_ang):
            dt = t[j] - tb
            c = cp[j] - yb if wp[j] > 0.0 else 0.0
            dtp[j] = dt
            cp[j] = c
            stt += wp[j] * dt * dt
            sty0 += wp[j] * dt * c
        safe_tt = stt if stt > 0.0 else 1.0
        out[10, m] = stt
        out[11, m] = used
        zc = z_start[m]
        lo = lo_start[m]
        hi = hi_start[m]
        for it in range(max_iter):
            k = int((zc - z_first) / z_step)
            k = min(max(k, 0), n_int - 1)
            s = zc - (z_first + k * z_step)
            for j in range(n_ang):
                c0 = coef[k, j, 0]
                c1 = coef[k, j, 1]
                c2 = coef[k, j, 2]
                c3 = coef[k, j, 3]
                lval[j] = ((c0 * s + c1) * s + c2) * s + c3
                lz[j] = (c0 * (1.5 * s) + c1) * (2.0 * s) + c2
                lzz[j] = (c0 * (3.0 * s) + c1) * 2.0
            sl = 0.0
            stl = 0.0
            for j in range(n_ang):
                sl += wp[j] * lval[j]
                stl += wp[j] * dtp[j] * lval[j]
            lbar = sl / safe0
            sty = sty0 - stl
            raw = -sty / safe_tt
            beta = min(max(raw, b_lo), b_hi)
            free_b = raw == beta
            a = yb - lbar + beta * tb
            g = 0.0
            slz = 0.0
            stlz = 0.0
            sll = 0.0
            wrzz = 0.0
            chi2 = 0.0
            for j in range(n_ang):
                wj = wp[j]
                dt = dtp[j]
                r = cp[j] - lval[j] + lbar + beta * dt
                wr = wj * r
                g += wr * lz[j]
                slz += wj * lz[j]
                stlz += wj * dt * lz[j]
                sll += wj * lz[j] * lz[j]
                wrzz += wr * lzz[j]
                chi2 += wr * r
            g *= -2.0
            slz /= safe0
            dbeta = stlz / safe_tt if free_b else 0.0
            gn = sll - slz * slz * s0 - dbeta * stlz
            hess = 2.0 * (max(gn, 0.0) - wrzz)
            da = -slz + dbeta * tb
            if g <= 0.0:
                lo = max(lo, zc)
            if g >= 0.0:
                hi = min(hi, zc)
            curved = hess > 0.0
            newton = zc - g / (hess if curved else 1.0)
            at_lo = lo <= z_lo
            at_hi = hi >= z_hi
            cand = max(newton, z_lo) if at_lo else newton
            cand = min(cand, z_hi) if at_hi else cand
            inside = curved and (cand > lo or at_lo) and (cand < hi or at_hi)
            if not inside:
                cand = 0.5 * (lo + hi)
            cand = min(max(cand, z_lo), z_hi)
            step = cand - zc
            iters[m] = it + 1
            if abs(step) <= xtol * (1.0 + abs(zc)) or g == 0.0 or hi - lo <= xtol or it == max_iter - 1:
                sd = step if inside else 0.0
                out[0, m] = zc + sd
                out[1, m] = a + da * sd
                out[2, m] = min(max(beta + dbeta * sd, b_lo), b_hi)
                out[3, m] = max(chi2 + 0.5 * g * sd, 0.0)
                out[4, m] = s0
                out[5, m] = -s0 * tb
                out[6, m] = slz * s0
                out[7, m] = stt + s0 * tb * tb
                out[8, m] = -(stlz + tb * slz * s0)
                out[9, m] = sll
                break
            zc = cand


@njit(cache=True, nogil=True, error_model="numpy")
def _marginal_buf(
    chi2: np.ndarray,
    beta: np.ndarray,
    nodes: np.ndarray,
    dn: np.ndarray,
    p: int,
    s2: float,
    var_beta_n: float,
    n_hat: float,
    vl: float,
    chi2_hat: float,
    beta_hat: float,
    var_local_b: float,
    buf: np.ndarray,
) -> tuple[float, float]:
    """(σ_n², σ_β²) of `_marginal_var` of solve_corrected_bk (Eqs. V2-V3) for pixel column p of chi2,
    beta (N, P): second moments about (n_hat, beta_hat), not central ones; vl <= 0: no local Laplace
    term (Eq. V2 on the nodes alone); dn: the trapezoid weights; buf (2, ≥ 2 N): the work space of
    its exponentials (the caller's, reused across pixels). The node terms'
    exp(−(χ²_k − χ²_min) / (2 s²)) and, with the local term, exp(−(n_k − n̂)² / (2 vl)) are computed
    as one vector of arguments through `analysis.models.vexp.vexp` (AVX2; libm's exp is a scalar
    call per node: ~8 ns, ~30 a pixel), within 4e-16 of math.exp."""
    n_nodes = nodes.size
    root2 = math.sqrt(2.0)
    root2pi = math.sqrt(2.0 * math.pi)
    c0 = chi2[0, p]
    for k in range(1, n_nodes):
        c0 = min(c0, chi2[k, p])
    scale = -0.5 / (s2 if s2 > 0.0 else 1.0)
    local = vl > 0.0
    tot = 0.0
    snn = 0.0
    sbb = 0.0
    g0 = 0.0
    if local:
        # the local basin: exp(-(n - n_hat)^2 / (2 vl)) truncated to the range, moments exact
        c0 = min(c0, chi2_hat)
        g0 = math.exp(max((chi2_hat - c0) * scale, -700.0))
        sig = math.sqrt(vl)
        a = (nodes[0] - n_hat) / sig
        b = (nodes[n_nodes - 1] - n_hat) / sig
        z = 0.5 * (math.erf(b / root2) - math.erf(a / root2))
        if z > 0.0:
            pa = math.exp(-0.5 * a * a) / root2pi
            pb = math.exp(-0.5 * b * b) / root2pi
            mass = sig * root2pi * z * g0
            tot = mass
            snn = mass * vl * (1.0 + (a * pa - b * pb) / z)
            sbb = mass * var_local_b
    arg = buf[0]
    ex = buf[1]
    for k in range(n_nodes):
        arg[k] = max((chi2[k, p] - c0) * scale, -700.0)
    m = n_nodes
    if local:
        for k in range(n_nodes):
            x = nodes[k] - n_hat
            arg[n_nodes + k] = -0.5 * x * x / vl
        m = 2 * n_nodes
    vexp(arg, ex, m)
    for k in range(n_nodes):
        x = nodes[k] - n_hat
        q = ex[k]
        if local:
            q = max(q - g0 * ex[n_nodes + k], 0.0)
        q *= dn[k]
        y = beta[k, p] - beta_hat
        tot += q
        snn += q * x * x
        sbb += q * (y * y + var_beta_n)
    if tot <= 0.0:  # no mass anywhere (cannot happen with n_hat inside the range): keep V2's local
        return max(vl, 0.0), var_local_b
    # second moments about the reported (n_hat, beta_hat), not central ones (Eq. V3)
    return snn / tot, sbb / tot


@njit(cache=True, nogil=True, error_model="numpy")
def _interp(x: float, xp: np.ndarray, fp: np.ndarray) -> float:
    """np.interp(x, xp, fp) for one x (xp increasing, at least two nodes), the same operations as
    numpy's (and numba's) for a scalar: fp[0] below xp[0], fp[-1] above xp[-1], fp[j] at a node,
    else (fp[j + 1] − fp[j]) / (xp[j + 1] − xp[j]) · (x − xp[j]) + fp[j] with xp[j] ≤ x < xp[j + 1];
    NaN for NaN. numba's np.interp of a scalar allocates its input, output and slope arrays on
    every call: ~0.45 µs a pixel, half of `finish` at 2 MP."""
    m = xp.size
    if x > xp[m - 1]:
        return fp[m - 1]
    if x < xp[0]:
        return fp[0]
    j = 0
    while j < m - 1 and x >= xp[j + 1]:
        j += 1
    if j == m - 1 or xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[j]


@njit(cache=True, nogil=True, error_model="numpy")
def finish(
    ref: np.ndarray,
    iters: np.ndarray,
    alt: np.ndarray,
    chi2: np.ndarray,
    beta: np.ndarray,
    nodes: np.ndarray,
    dn: np.ndarray,
    spacing: np.ndarray,
    b_lo: float,
    b_hi: float,
    n_lo: float,
    n_hi: float,
    eps_b: float,
    eps_n: float,
    absolute: int,
    res: np.ndarray,
) -> None:
    """Step 4 of solve_corrected_bk per pixel, after `refine`: the lower of the two refined starts,
    the covariance (JᵀWJ)⁻¹ by the adjugate of its Jacobi-scaled form (`_inverse_diag`), s², the
    marginal variances of Eqs. V2-V3 (`_marginal_buf`) where they apply, σ, valid and at_bound, the
    same operations in the same order as the numpy code of `fit_corrected_bk` it replaces (one pass
    per pixel instead of ~60 numpy passes). ref (12, P + A), iters (P + A,): refine's output for
    the P pixels, then for the second starts of the pixels alt (A,); chi2, beta (N, P): the scan's;
    nodes, dn, spacing (N,): n_k, the trapezoid weights, np.gradient(nodes); absolute: 1 for
    absolute weights (s² = 1). Fills res (11, P): a, β, n, σ_a, σ_β, σ_n, χ², angles used,
    iterations, valid, at_bound (the last four as 0/1 or counts in float64)."""
    p_all = res.shape[1]
    n_alt = alt.size
    buf = np.empty((2, 2 * nodes.size))
    for p in range(p_all):
        res[8, p] = iters[p]
        res[9, p] = p  # the picked column (replaced below)
    for i in range(n_alt):
        q = alt[i]
        res[8, q] = iters[q] + iters[p_all + i]  # both starts' iterations, whichever is picked
        if ref[3, p_all + i] < ref[3, q]:
            res[9, q] = p_all + i
    # the scan's χ² and β of a block of pixels, copied row by row into (N, blk) buffers that stay in
    # L1 (a pixel's column alone is N cache lines P elements apart)
    blk = 32
    cblk = np.empty((nodes.size, blk))
    bblk = np.empty((nodes.size, blk))
    for p in range(p_all):
        q = p % blk
        if q == 0:
            nb = min(blk, p_all - p)
            for k in range(nodes.size):
                for i in range(nb):
                    cblk[k, i] = chi2[k, p + i]
                    bblk[k, i] = beta[k, p + i]
        m = int(res[9, p])
        n = min(max(1.0 + math.exp(ref[0, m]), n_lo), n_hi)
        a = ref[1, m]
        b = ref[2, m]
        c = ref[3, m]
        h0, h1, h2, h3, h4, h5 = ref[4, m], ref[5, m], ref[6, m], ref[7, m], ref[8, m], ref[9, m]
        d0 = math.sqrt(max(h0, 1e-300))
        d1 = math.sqrt(max(h3, 1e-300))
        d2 = math.sqrt(max(h5, 1e-300))
        a01, a02, a12 = h1 / (d0 * d1), h2 / (d0 * d2), h4 / (d1 * d2)
        c00 = 1.0 - a12 * a12
        c11 = 1.0 - a02 * a02
        c22 = 1.0 - a01 * a01
        det = 1.0 + 2.0 * a01 * a02 * a12 - a01 * a01 - a02 * a02 - a12 * a12
        determined = det > 1e-12 and h0 > 0 and h3 > 0 and h5 > 0
        safe = det if determined else 1.0
        ia = c00 / safe / (d0 * d0)
        ib = c11 / safe / (d1 * d1)
        iz = c22 / safe / (d2 * d2)
        inn = iz * ((n - 1.0) * (n - 1.0))  # σ_n = (n − 1) σ_z
        used = ref[11, p]
        dof = int(used) - 3
        if absolute:
            s2 = 1.0
        else:
            determined = determined and dof > 0
            s2 = c / (dof if dof > 0 else 1)
        var_a = s2 * ia
        var_b = s2 * ib
        var_n = s2 * inn
        wide = determined and math.sqrt(max(var_n, 0.0)) > 2.0 * _interp(n, nodes, spacing)
        if determined and var_n > 0:
            stt = ref[10, p]
            vbn = s2 / (stt if stt > 0 else 1.0)
            local = 0.0 if wide else var_n
            var_n, var_b = _marginal_buf(cblk, bblk, nodes, dn, q, s2, vbn, n, local, c, b, var_b, buf)
        res[0, p] = a
        res[1, p] = b
        res[2, p] = n
        res[3, p] = math.sqrt(max(var_a, 0.0)) if determined else np.inf
        res[4, p] = math.sqrt(max(var_b, 0.0)) if determined else np.inf
        res[5, p] = math.sqrt(max(var_n, 0.0)) if determined else np.inf
        res[6, p] = c
        res[7, p] = used
        valid = used >= 3 and math.isfinite(c)
        res[9, p] = 1.0 if valid else 0.0
        on_b = b <= b_lo + eps_b or b >= b_hi - eps_b
        at_bound = valid and (on_b or n <= n_lo + eps_n or n >= n_hi - eps_n)
        res[10, p] = 1.0 if at_bound else 0.0


@njit(cache=True, nogil=True, error_model="numpy")
def entry_weights(
    vals: np.ndarray,
    smooth: np.ndarray,
    gain: float,
    floor_var: float,
    snr2: float,
    w: np.ndarray,
    safe: np.ndarray,
    corr: np.ndarray,
) -> None:
    """The weights of `roughness_map._fit_pixels` (Eq. N2) in one pass instead of ~15 numpy
    passes, the same floating-point operations in the same order. vals, smooth: (J, P) intensity
    and its smoothed copy (NaN = masked); an entry is kept when Î > 0, Î² ≥ snr2 V(Î) and I > 0,
    V(Î) = floor_var + gain Î. Fills (J, P) float64: w = Î² / V(Î) divided by its column's peak
    (0 where left out), safe = I (1 where left out, for ln I) and corr = V(Î) / (2 Î²) (0 there)."""
    n_ang, n_pix = vals.shape
    peak = np.zeros(n_pix)
    for j in range(n_ang):
        for p in range(n_pix):
            sm = np.float64(smooth[j, p])
            v = np.float64(vals[j, p])
            ok = sm > 0.0
            if not ok:
                sm = 1.0
            var = sm * gain
            var += floor_var
            s2 = sm * sm
            ok = ok and s2 >= snr2 * var and v > 0.0
            if ok:
                wj = s2 / var
                w[j, p] = wj
                safe[j, p] = v
                corr[j, p] = var / sm / sm * 0.5
                peak[p] = max(peak[p], wj)
            else:
                w[j, p] = 0.0
                safe[j, p] = 1.0
                corr[j, p] = 0.0
    for p in range(n_pix):
        if peak[p] > 0.0:
            for j in range(n_ang):
                w[j, p] /= peak[p]

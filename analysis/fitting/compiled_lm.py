"""problem._levenberg_marquardt_2 and problem._stencil_2 with the model's compiled form, as one
function numba compiles (analysis/fitting/compiled.py builds it ahead of time; this module imports
numba and is imported only then).

The same algorithm step for step: the same points, steps, formulas, damping, stops and multistart
budget, in the same IEEE operations where the Python code uses scalars (its min/max kept as
Python's, NaN included; the gain ratio's cube as pow); the sums over the measurements that the
Python code forms as matrix products are loops here (so they round differently, ~1e-16 relative).
The parameter vectors go from internal coordinates to the model's parameters as
ParameterSet.model_kwargs maps them, described by arrays (`compiled.parameter_map`): per model
parameter, kind 0 a free coordinate (natural value exp(u) in log space, clipped to its bounds),
1 a constant (held or default), 2 a tie (the ratio of two free coordinates' natural values, clipped
to the tie's bounds).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numba import njit


@njit(error_model="numpy")
def _pmax(a: float, b: float) -> float:
    """Python's max(a, b)."""
    return b if b > a else a


@njit(error_model="numpy")
def _pmin(a: float, b: float) -> float:
    """Python's min(a, b)."""
    return b if b < a else a


@njit(error_model="numpy")
def _npclip(v: float, lo: float, hi: float) -> float:
    """np.minimum(np.maximum(v, lo), hi) (NaN kept)."""
    if v != v:
        return v
    v = lo if lo > v else v
    return hi if hi < v else v


@njit(error_model="numpy")
def _normal(j: np.ndarray, r: np.ndarray, s: int, g: np.ndarray, nn: np.ndarray) -> None:
    """Start s's gradient and normal matrix of the residuals: g[s] = J^T r, nn[s] = J^T J (J: j[s],
    (n, 2); r: r[s], (n,)), summed in the order of the measurements."""
    n = r.shape[1]
    for jj in range(2):
        gv = 0.0
        for i in range(n):
            gv += j[s, i, jj] * r[s, i]
        g[s, jj] = gv
        for kk in range(2):
            nv = 0.0
            for i in range(n):
                nv += j[s, i, jj] * j[s, i, kk]
            nn[s, jj, kk] = nv


@njit(error_model="numpy")
def _pd_closed(a: float, b: float, b10: float, c: float) -> bool:
    """problem._pd_closed."""
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c) and math.isfinite(b10)):
        return False
    half = 0.5 * (a + c)
    top = half + math.sqrt(_pmax(half * half - (a * c - b * b), 0.0))
    return top > 0 and (a * c - b * b) > 1e-10 * top * top


@njit(error_model="numpy")
def _pd_kept(h00: float, h01: float, h10: float, h11: float, k0: bool, k1: bool) -> bool:
    """problem._pd_kept."""
    a0 = h00 if k0 else 0.0
    b = h01 if (k0 and k1) else 0.0
    b10 = h10 if (k1 and k0) else 0.0
    c0 = h11 if k1 else 0.0
    if not (math.isfinite(a0) and math.isfinite(b) and math.isfinite(b10) and math.isfinite(c0)):
        return False
    fill = _pmax(abs(a0), abs(c0))
    a = a0 + (0.0 if k0 else fill)
    c = c0 + (0.0 if k1 else fill)
    half, rad = 0.5 * (a + c), math.hypot(0.5 * (a - c), b)
    ev0, ev1 = half - rad, half + rad
    return ev0 > 1e-10 * _pmax(abs(ev1), 1e-300)


def _make_model(values: Callable[..., int]) -> Callable[..., int]:
    """The model at rows of internal coordinates with the compiled form `values` bound in."""

    @njit(error_model="numpy")
    def model(pts: np.ndarray, kind: np.ndarray, ia: np.ndarray, ib: np.ndarray, c0: np.ndarray,
              c1: np.ndarray, flog: np.ndarray, flo: np.ndarray, fhi: np.ndarray, geo: np.ndarray,
              mtol: float, tabs: np.ndarray, gh: np.ndarray, rules: np.ndarray, f: np.ndarray) -> int:
        """f (n, M) at the M rows of pts (internal coordinates), ParameterSet.model_kwargs' map."""
        npt, nfree = pts.shape[0], pts.shape[1]
        k = kind.size
        P = np.empty((npt, k))
        v = np.empty(nfree)
        for r in range(npt):
            for j in range(nfree):
                u = pts[r, j]
                e = math.exp(_npclip(u, -700.0, 700.0))
                v[j] = _npclip(e if flog[j] else u, flo[j], fhi[j])
            for i in range(k):
                if kind[i] == 0:
                    P[r, i] = v[ia[i]]
                elif kind[i] == 1:
                    P[r, i] = c0[i]
                else:
                    P[r, i] = _npclip(v[ia[i]] / v[ib[i]], c0[i], c1[i])
        return values(P, geo, mtol, f, tabs, gh, rules)

    return model


def make_costs(values: Callable[..., int], bad_cost: float) -> Callable[..., int]:
    """The exported start-grid costs (compiled.COSTS_SIGNATURE): problem.Problem.costs of the model
    at the rows of U (M, p) (internal coordinates, any number p of free coordinates), chi^2 with the
    scale profiled out per row, `bad_cost` where the model or chi^2 is not finite, into out (M,);
    returns the model's error code (0: none)."""
    model = _make_model(values)

    def costs(U: np.ndarray, out: np.ndarray, y: np.ndarray, w: np.ndarray, kind: np.ndarray,
              ia: np.ndarray, ib: np.ndarray, c0: np.ndarray, c1: np.ndarray, flog: np.ndarray,
              flo: np.ndarray, fhi: np.ndarray, geo: np.ndarray, mtol: float, tabs: np.ndarray,
              gh: np.ndarray, rules: np.ndarray) -> int:
        M, n = U.shape[0], y.size
        f = np.empty((n, M))
        err = model(U, kind, ia, ib, c0, c1, flog, flo, fhi, geo, mtol, tabs, gh, rules, f)
        if err:
            return err
        for col in range(M):
            good = True
            den = 0.0
            num = 0.0
            for i in range(n):
                v = f[i, col]
                if not math.isfinite(v):
                    good = False
                    v = 0.0
                    f[i, col] = 0.0
                den += (w[i] * w[i]) * (v * v)
                num += (w[i] * w[i] * y[i]) * v
            sc = num / den if den > 0 else 0.0
            c = 0.0
            for i in range(n):
                r = w[i] * (y[i] - sc * f[i, col])
                c += r * r
            out[col] = c if (good and math.isfinite(c)) else bad_cost
        return 0

    return costs


def make_lm2(values: Callable[..., int], constants: tuple[float, int, float, float]) -> Callable[..., int]:
    """The exported solver (compiled.SIGNATURE) with the compiled form `values`
    (analysis/models/compiled_series.py's signature) and problem.py's (BAD_COST, EXTRA_ITERATIONS,
    H_REL, H2_REL) bound in (numba freezes them)."""
    BAD_COST, EXTRA_ITERATIONS, H_REL, H2_REL = constants  # noqa: N806 (the names of problem.py)

    model = _make_model(values)

    @njit(error_model="numpy")
    def stencil(us: np.ndarray, fc: np.ndarray, precise: bool, lo: np.ndarray, hi: np.ndarray,
                y: np.ndarray, w: np.ndarray, w2: np.ndarray, w2y: np.ndarray, mp: Any,
                r_o: np.ndarray, j_o: np.ndarray, c_o: np.ndarray, h_o: np.ndarray, f_o: np.ndarray,
                df_o: np.ndarray, g_o: np.ndarray, nn_o: np.ndarray) -> tuple[int, int]:
        """problem._stencil_2 at the rows of us (mt, 2): r, J, cost, H, f, df/du, J^T r, J^T J into
        the outputs (rows 0 .. mt - 1); (evaluations, model error code)."""
        kind, ia, ib, c0, c1, flog, flo, fhi, geo, mtol, tabs, gh, rules = mp
        mt = us.shape[0]
        n = y.size
        q = fc.size
        ho = 1 + 2 * q if precise else 1
        npts = ho + 2 * q + (2 if q == 2 else 0)
        pts = np.empty((mt * npts, 2))
        a_l = np.empty((mt, 2))
        b_l = np.empty((mt, 2))
        spans = np.empty((mt, 2))
        ja = np.empty(2)
        jb = np.empty(2)
        wide = True
        for s in range(mt):
            u0, u1 = us[s, 0], us[s, 1]
            for t in range(q):
                j = fc[t]
                x = us[s, j]
                mag = _pmax(1.0, abs(x))
                a_l[s, t] = _pmin(x + H2_REL * mag, hi[j]) - x
                b_l[s, t] = x - _pmax(x - H2_REL * mag, lo[j])
                if precise:
                    ja[t] = _pmin(x + H_REL * mag, hi[j]) - x
                    jb[t] = x - _pmax(x - H_REL * mag, lo[j])
                else:
                    ja[t], jb[t] = a_l[s, t], b_l[s, t]
                spans[s, t] = ja[t] + jb[t]
                wide = wide and spans[s, t] > 0
            base = s * npts
            pts[base, 0], pts[base, 1] = u0, u1
            p = base + 1
            for stage in range(2 if precise else 1):
                for t in range(q):  # x + a
                    up = ja[t] if (precise and stage == 0) else a_l[s, t]
                    if fc[t] == 0:
                        pts[p, 0], pts[p, 1] = u0 + up, u1
                    else:
                        pts[p, 0], pts[p, 1] = u0, u1 + up
                    p += 1
                for t in range(q):  # x + (-b)
                    dn = jb[t] if (precise and stage == 0) else b_l[s, t]
                    if fc[t] == 0:
                        pts[p, 0], pts[p, 1] = u0 + (-dn), u1
                    else:
                        pts[p, 0], pts[p, 1] = u0, u1 + (-dn)
                    p += 1
            if q == 2:
                pts[p, 0], pts[p, 1] = u0 + a_l[s, 0], u1 + a_l[s, 1]
                pts[p + 1, 0], pts[p + 1, 1] = u0 + (-b_l[s, 0]), u1 + (-b_l[s, 1])
        M = mt * npts
        f = np.empty((n, M))
        err = model(pts, kind, ia, ib, c0, c1, flog, flo, fhi, geo, mtol, tabs, gh, rules, f)
        if err:
            return M, err
        good = np.ones(M, np.bool_)
        for col in range(M):
            for i in range(n):
                if not math.isfinite(f[i, col]):
                    good[col] = False
                    f[i, col] = 0.0
        den = np.empty(M)
        positive = True
        for col in range(M):
            d = 0.0
            for i in range(n):
                d += w2[i] * (f[i, col] * f[i, col])
            den[col] = d
            positive = positive and d > 0
        sc = np.empty(M)
        cc = np.empty(M)
        for col in range(M):
            num = 0.0
            for i in range(n):
                num += w2y[i] * f[i, col]
            if positive or den[col] > 0:
                sc[col] = num / den[col]
            else:
                sc[col] = 0.0
            c = 0.0
            for i in range(n):
                r = w[i] * (y[i] - sc[col] * f[i, col])
                c += r * r
            cc[col] = c if (good[col] and math.isfinite(c)) else BAD_COST
        dfq = np.empty((n, 2))
        nan = math.nan
        for s in range(mt):
            base = s * npts
            s0 = sc[base]
            d0 = den[base]
            den0 = d0 if d0 > 0 else 1.0
            for t in range(q):
                span = spans[s, t]
                if not wide and not span > 0:
                    span = math.inf
                for i in range(n):
                    dfq[i, t] = (f[i, base + 1 + t] - f[i, base + 1 + q + t]) / span
            ds = np.zeros(2)
            for i in range(n):
                coef = (w2y[i] - (2.0 * s0) * (w2[i] * f[i, base])) / den0
                for t in range(q):
                    ds[t] += coef * dfq[i, t]
            ok = True
            for i in range(n):
                f_o[s, i] = f[i, base]
                r_o[s, i] = w[i] * (y[i] - s0 * f[i, base])
                for jj in range(2):
                    j_o[s, i, jj] = 0.0
                    df_o[s, i, jj] = 0.0
                for t in range(q):
                    jv = -w[i] * (s0 * dfq[i, t] + f[i, base] * ds[t])
                    ok = ok and math.isfinite(jv)
                    j_o[s, i, fc[t]] = jv
                    df_o[s, i, fc[t]] = dfq[i, t]
            c_o[s] = cc[base] if ok else BAD_COST
            if not ok:
                for i in range(n):
                    for jj in range(2):
                        j_o[s, i, jj] = 0.0
            c0 = cc[base]
            for jj in range(2):
                for kk in range(2):
                    h_o[s, jj, kk] = 0.0
            for t in range(q):
                j = fc[t]
                a, b = a_l[s, t], b_l[s, t]
                if a > 0 and b > 0:
                    up, dn = cc[base + ho + t], cc[base + ho + q + t]
                    h_o[s, j, j] = 2.0 * ((up - c0) / a - (c0 - dn) / b) / (a + b)
                else:
                    h_o[s, j, j] = nan
            if q == 2:
                a0, a1, b0, b1 = a_l[s, 0], a_l[s, 1], b_l[s, 0], b_l[s, 1]
                room = a0 > 0 and b0 > 0 and a1 > 0 and b1 > 0
                if room and a0 == b0 and a1 == b1:
                    x = cc[base + ho + 4] + cc[base + ho + 5] - cc[base + ho] - cc[base + ho + 2]
                    x = x - cc[base + ho + 1] - cc[base + ho + 3] + 2.0 * c0
                    h_o[s, 0, 1] = h_o[s, 1, 0] = x / (2.0 * a0 * a1)
                else:
                    h_o[s, 0, 1] = h_o[s, 1, 0] = nan
            _normal(j_o, r_o, s, g_o, nn_o)
        return M, 0

    def lm2(U: np.ndarray, C: np.ndarray, H: np.ndarray, R: np.ndarray, J: np.ndarray, F0: np.ndarray,
            DF: np.ndarray, EX: np.ndarray, conv: np.ndarray, info: np.ndarray, has_state: bool,
            fixed: np.ndarray, has_fix: bool, budget: bool, precise: bool, tol: float, max_iterations: int,
            y: np.ndarray, w: np.ndarray, lo: np.ndarray, hi: np.ndarray, kind: np.ndarray, ia: np.ndarray,
            ib: np.ndarray, c0m: np.ndarray, c1m: np.ndarray, flog: np.ndarray, flo: np.ndarray,
            fhi: np.ndarray, geo: np.ndarray, mtol: float, tabs: np.ndarray, gh: np.ndarray,
            rules: np.ndarray) -> int:
        """problem._levenberg_marquardt_2 in place: U (m, 2) the starts, then the optima; C, H, R, J,
        F0, DF, EX the state (read when has_state, else computed at U; written at the end); conv the
        converged flags; info = (iterations, evaluations, model error code). Returns iterations."""
        m, n = U.shape[0], y.size
        w2 = w * w
        w2y = w2 * y
        mp = (kind, ia, ib, c0m, c1m, flog, flo, fhi, geo, mtol, tabs, gh, rules)
        nfc = 0
        for j in range(2):
            if not (has_fix and fixed[j]):
                nfc += 1
        fc = np.empty(nfc, np.int64)
        t = 0
        for j in range(2):
            if not (has_fix and fixed[j]):
                fc[t] = j
                t += 1
        G = np.empty((m, 2))
        NN = np.empty((m, 2, 2))
        evals = 0
        info[2] = 0
        if not has_state:
            e, err = stencil(U, fc, precise, lo, hi, y, w, w2, w2y, mp, R, J, C, H, F0, DF, G, NN)
            evals += e
            if err:
                info[1], info[2] = evals, err
                return 0
            for s in range(m):
                EX[s] = precise and not has_fix
        else:
            for s in range(m):
                _normal(J, R, s, G, NN)
        lam = np.full(m, 1e-3)
        shrink = np.ones(m)
        nu = np.full(m, 2.0)
        active = np.empty(m, np.bool_)
        for s in range(m):
            active[s] = C[s] < BAD_COST
            conv[s] = False
        bottom = np.full(m, -math.inf)
        trials = np.empty((m, 2))
        rows = np.empty(m, np.int64)
        preds = np.empty(m)
        gsteps = np.empty(m)
        rt = np.empty((m, n))
        jt = np.empty((m, n, 2))
        ct = np.empty(m)
        ht = np.empty((m, 2, 2))
        ft = np.empty((m, n))
        dft = np.empty((m, n, 2))
        gt = np.empty((m, 2))
        nt = np.empty((m, 2, 2))
        lo0, lo1, hi0, hi1 = lo[0], lo[1], hi[0], hi[1]
        fx0 = has_fix and fixed[0]
        fx1 = has_fix and fixed[1]
        it = 0
        first_done = -1
        while it < max_iterations:
            anyact = False
            for s in range(m):
                anyact = anyact or active[s]
            if not anyact:
                break
            it += 1
            bounded = has_fix
            if not bounded:
                for s in range(m):
                    if active[s]:
                        x0, x1 = U[s, 0], U[s, 1]
                        if x0 <= lo0 or x0 >= hi0 or x1 <= lo1 or x1 >= hi1:
                            bounded = True
                            break
            nt_rows = 0
            for s in range(m):
                if not active[s]:
                    continue
                g0, g1 = G[s, 0], G[s, 1]
                u0, u1, cs = U[s, 0], U[s, 1], C[s]
                h00, h01, h10, h11 = 0.5 * H[s, 0, 0], 0.5 * H[s, 0, 1], 0.5 * H[s, 1, 0], 0.5 * H[s, 1, 1]
                if not bounded:
                    k0, k1 = True, True
                    if _pd_closed(h00, h01, h10, h11):
                        a00, a01, a10, a11 = h00, h01, h10, h11
                    else:
                        a00, a01, a10, a11 = NN[s, 0, 0], NN[s, 0, 1], NN[s, 1, 0], NN[s, 1, 1]
                else:
                    fr0 = fx0 or (u0 <= lo0 and g0 > 0) or (u0 >= hi0 and g0 < 0)
                    fr1 = fx1 or (u1 <= lo1 and g1 > 0) or (u1 >= hi1 and g1 < 0)
                    k0, k1 = not fr0, not fr1
                    if _pd_kept(h00, h01, h10, h11, k0, k1):
                        a00, a01, a10, a11 = h00, h01, h10, h11
                    else:
                        a00, a01, a10, a11 = NN[s, 0, 0], NN[s, 0, 1], NN[s, 1, 0], NN[s, 1, 1]
                    if fr0:
                        g0 = 0.0
                    if fr1:
                        g1 = 0.0
                    a00 = a00 if k0 else 0.0
                    a01 = a01 if (k0 and k1) else 0.0
                    a10 = a10 if (k1 and k0) else 0.0
                    a11 = a11 if k1 else 0.0
                e0, e1 = (0.0 if k0 else 1.0), (0.0 if k1 else 1.0)
                tiny = 1e-12 * _pmax(_pmax(a00, a11), 1e-300)
                ds0, ds1 = _pmax(a00, tiny), _pmax(a11, tiny)
                gnorm = _pmax(abs(g0) / math.sqrt(ds0), abs(g1) / math.sqrt(ds1))
                gnorm = gnorm / math.sqrt(_pmax(cs, 1e-300))
                ls = lam[s]
                p00, p11 = a00 + ls * ds0 + e0, a11 + ls * ds1 + e1
                q00, q11 = a00 + 1e-12 * ds0 + e0, a11 + 1e-12 * ds1 + e1
                det1, det2 = p00 * p11 - a01 * a10, q00 * q11 - a01 * a10
                if det1 == 0.0 or not math.isfinite(det1) or det2 == 0.0 or not math.isfinite(det2):
                    st0, st1 = -g0 / (ds0 * (1.0 + ls)), -g1 / (ds1 * (1.0 + ls))
                    bottom[s] = -math.inf
                else:
                    st0, st1 = -((p11 * g0 - a01 * g1) / det1), -((p00 * g1 - a10 * g0) / det1)
                    full0, full1 = -((q11 * g0 - a01 * g1) / det2), -((q00 * g1 - a10 * g0) / det2)
                    bottom[s] = cs + (g0 * full0 + g1 * full1)
                sh = shrink[s]
                tr0 = _pmin(_pmax(u0 + sh * st0, lo0), hi0)
                tr1 = _pmin(_pmax(u1 + sh * st1, lo1), hi1)
                st0, st1 = tr0 - u0, tr1 - u1
                moved = _pmax(abs(st0) / (abs(u0) + tol), abs(st1) / (abs(u1) + tol))
                quad = st0 * a00 * st0 + st0 * a01 * st1 + st1 * a10 * st0 + st1 * a11 * st1
                pred = -(2.0 * (g0 * st0 + g1 * st1) + quad)
                if moved <= tol or gnorm <= tol or cs == 0.0 or (0 <= pred and pred <= 1e-2 * tol * cs):
                    conv[s], active[s] = True, False
                    continue
                rows[nt_rows] = s
                trials[nt_rows, 0], trials[nt_rows, 1] = tr0, tr1
                preds[nt_rows], gsteps[nt_rows] = pred, g0 * st0 + g1 * st1
                nt_rows += 1
            if nt_rows:
                e, err = stencil(trials[:nt_rows], fc, precise, lo, hi, y, w, w2, w2y, mp,
                                 rt, jt, ct, ht, ft, dft, gt, nt)
                evals += e
                if err:
                    info[0], info[1], info[2] = it, evals, err
                    return it
                exact_now = precise and not has_fix
                for k in range(nt_rows):
                    s = rows[k]
                    pred, g_step = preds[k], gsteps[k]
                    cs, cn = C[s], ct[k]
                    actual = cs - cn
                    better = cn < cs
                    rho = actual / pred if pred > 0 else 0.0
                    done = better and actual <= tol * cs and pred <= tol * cs
                    if better:
                        U[s, 0], U[s, 1], C[s] = trials[k, 0], trials[k, 1], cn
                        for jj in range(2):
                            G[s, jj] = gt[k, jj]
                            for kk in range(2):
                                H[s, jj, kk] = ht[k, jj, kk]
                                NN[s, jj, kk] = nt[k, jj, kk]
                        for i in range(n):
                            R[s, i] = rt[k, i]
                            F0[s, i] = ft[k, i]
                            for jj in range(2):
                                J[s, i, jj] = jt[k, i, jj]
                                DF[s, i, jj] = dft[k, i, jj]
                        EX[s] = exact_now
                        lam[s] *= _pmax(0.1, 1.0 - (2.0 * rho - 1.0) ** 3.0)
                        nu[s] = 2.0
                        shrink[s] = _pmin(1.0, 2.0 * shrink[s])
                    else:
                        lam[s] *= nu[s]
                        nu[s] *= 2.0
                        gd = 2.0 * g_step
                        curv = (cn - cs) - gd
                        tstar = -gd / (2.0 * curv) if curv > 0 else 0.5
                        shrink[s] = _pmin(_pmax(tstar, 0.1), 0.5)
                    if done or nu[s] > 2.0**40:
                        conv[s], active[s] = True, False
            anyconv = False
            for s in range(m):
                anyconv = anyconv or conv[s]
            if budget and anyconv:
                first_done = it if first_done < 0 else first_done
                if it - first_done >= EXTRA_ITERATIONS:
                    best = math.inf
                    for s in range(m):
                        if conv[s] and C[s] < best:
                            best = C[s]
                    for s in range(m):
                        active[s] = active[s] and bottom[s] < best * (1.0 - 1e-6)
        info[0], info[1] = it, evals
        return it

    return lm2

"""The least-squares problem of one fit: the scale profiled out, one Jacobian, the covariance.

Model:  y_i = s f(x_i; p) + e_i,  e_i ~ N(0, sd_i^2),  w_i = 1 / sd_i.

Variable projection: for given shape parameters p the best scale is linear,
    s*(p) = sum(w^2 f y) / sum(w^2 f^2),
so the optimiser only sees r(p) = w (y - s*(p) f(p)). Its Jacobian follows from f and df/dp alone:
    dr/dp = -w (s* df/dp + f ds*/dp),  ds*/dp = (sum(w^2 y df) - 2 s* sum(w^2 f df)) / sum(w^2 f^2).

One Jacobian: df/dp comes from central differences (step 1e-6 max(1, |u|) in the internal
coordinates, shortened at a bound), computed for every parameter vector of a batch in one call of
the prepared model (`analysis.models.prepare`), with the parameter vectors as a trailing axis. The
same routine serves the optimiser and the covariance. The optimiser's `Problem.local` adds, in the
same model call, the points whose projected chi^2 give its Hessian (second differences at step
1e-4 max(1, |u|)); while exploring it takes J from those points too (1 + 2q + q(q - 1) model rows
per start for q free coordinates; a coordinate held by the profile is not differentiated).

Optimiser (`solve`): Levenberg-Marquardt with Marquardt's diagonal scaling, run on all starts of the
multistart at once (one model call per iteration for the whole batch), box bounds by projection
with an active set (a coordinate at its bound whose descent direction points outwards is frozen
for that step). A start stops when a step changes the cost by less than `tol` relative, moves the
coordinates by less than `tol` relative, or the gradient's scaled norm falls below `tol`. The
starts are distinct basins (fit.py: local minima of chi^2 on the start mesh; the brackets of the
local minima of a coarse chi^2 profile along the weakest parameter), refined to EXPLORE_TOL; the
best one then to `tol` with the precise J.

One free coordinate (`newton_1d`): Newton's method on the projected chi^2 c(u), every start at once
(one model call per iteration: u and two step pairs per start, c' and c'' from them), each start
kept inside the bracket of its basin (its grid neighbours), with the bookkeeping in Python floats:
for a few starts numpy's per-call overhead cost more than the model (vh-rough: ~0.45 ms of a 2.9 ms
fit per LM iteration). The same stopping rules; every start refined to `tol` (cheap in one dimension).
Two free coordinates (`_levenberg_marquardt_2`, `_stencil_2`): the same Levenberg-Marquardt, step for
step (same points, formulas, damping and stops; tests/analysis/test_fit_two_coordinates.py), with
the per-start arithmetic in Python floats (vh-series, two starts: ~0.68 ms per iteration became
~0.49 ms, of which the model's own call is ~0.15 ms; a shared machine, CPU time). Then the stencil's
points and steps as arrays, its masked divides and finiteness masks only where needed, the 2 x 2
solves unrolled, no gathered copies when every start is active: the explore phase's iteration
(bench seeds, 8.6 calls per fit) ~0.44-0.49 ms -> ~0.34-0.38 ms, its model call (Problem.shapes)
~0.16-0.18 -> ~0.13-0.14 ms, the steps bitwise the same. Then the per-start state (u, cost,
g = J^T r, J^T J, H) in Python floats, the arrays (r, J, f, df/du) kept as rows of the stencil batch
they came from (no gathers, stacked once at the end), g and J^T J for the batch in one matmul each,
the stencil's steps and points in Python floats (the same IEEE operations as the array code), its
sums as matmuls: ~13-15 % less CPU per vh-series fit, ~20 % per corrected-bk fit (interleaved runs on
the bench seeds, a loaded machine); chi^2 within 3e-13 relative and parameters within 1e-7 standard
errors of the previous code's, the same evaluations.

Compiled (`_levenberg_marquardt_compiled`, compiled.py, compiled_lm.py): for a model whose registry
entry has a compiled form (prepared_forms.CompiledForm: the bk and vh B-K series) and two free
coordinates, `_levenberg_marquardt_2` with `_stencil_2` and the model in one compiled function, so
each of a fit's three runs (profile, explore, refine) is one call instead of one Python model call and
stencil per iteration, and the start grid's chi^2 (`Problem.grid_costs`) one more (vh-series, bench
seeds: ~13 model calls of ~0.2 ms Python each; the fit's CPU time 5.2-5.9 -> 3.1-3.5 ms with the
solver, ~3.0 with the grid too, interleaved runs on a loaded machine). The same steps: the same
evaluations on the bench seeds and tests, chi^2 within 1e-12 relative on the bench seeds (8e-13
measured) and within 1e-10 in tests/analysis/test_fit_two_coordinates.py's wider cases; its sums
over the measurements round in another order, so a flat valley may stop elsewhere along it, as
under a 1-ulp change of the data. Other models, or no C compiler to build it: the Python code.

Covariance (`covariance`): C = b (J^T J)^+ in (s, u) from the Jacobian of the unprojected weighted
residuals at the optimum, by SVD (singular values below 1e-12 of the largest dropped: infinite
variance along them), with b = 1 (stderr taken as true) or b = max(1, chi^2 / dof) (Birge ratio).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from analysis.fitting.parameters import ParameterSet
from analysis.models import PreparedModel

H_REL = 1e-6
BAD_COST = 1e300
H2_REL = 1e-4  # the optimiser's stencil step (Problem.local; internal coordinates)
EXPLORE_TOL = 1e-4  # multistart: every start refined to this, then the best one to the tolerance
EXTRA_ITERATIONS = 1  # once one start has converged, the others get this many more iterations
TIE = 1e-9  # chi^2 values equal within this relative (+ absolute) difference are a tie
TWO_IN_FLOATS = True  # two coordinates: _levenberg_marquardt_2 (tests compare it with the array code)
COMPILED = True  # two coordinates, a compiled form: compiled.py's solver (tests compare it with Python's)
_UNSET = object()
PROFILE_TOL = 1e-4  # the coarse chi^2 profile: it only ranks its points, but a loose stop can stall far off


class Problem:
    """Weighted residuals of one model at one geometry with the scale profiled out."""

    def __init__(self, model: PreparedModel, y: np.ndarray, sd: np.ndarray, params: ParameterSet) -> None:
        """model: prepared at the measurement geometry with shape (n, 1); y, sd: (n,)."""
        self.model, self.params = model, params
        self.y, self.w = np.ascontiguousarray(y, dtype=float), 1.0 / sd
        self.w2 = self.w * self.w
        self.w2y = self.w2 * y
        self.wy, self.wcol, self.ycol = (self.w * y)[:, None], self.w[:, None], y[:, None]
        self.w2col, self.w2ycol, self.negwcol3 = self.w2[:, None], self.w2y[:, None], -self.w[:, None, None]
        self.ones = np.ones(y.size)
        self.evaluations = 0
        self.lower, self.upper = params.bounds()
        self.lower_list, self.upper_list = self.lower.tolist(), self.upper.tolist()
        # internal coordinates of the parameters' defaults (start values): ties are broken towards them
        self.home = np.array([float(p.to_internal(p.value)) for p in params.free], dtype=float)
        held = params.held
        self._held = {k: v for k, v in held.items()}
        self._compiled: Any = _UNSET

    def _context(self) -> Any:
        """compiled.context for this problem's model (None: the Python path); looked up once."""
        if self._compiled is _UNSET:
            self._compiled = None
            spec = getattr(self.model, "spec", None)
            if self.params.free and getattr(spec, "compiled", None) is not None:
                from analysis.fitting.compiled import context

                self._compiled = context(self.model, self.params, (BAD_COST, EXTRA_ITERATIONS, H_REL, H2_REL))
        return self._compiled

    def compiled(self) -> tuple[Any, tuple[Any, ...]] | None:
        """The compiled two-coordinate solver and its trailing arguments for this problem's model
        (compiled.context), or None (another number of free coordinates, or the Python path)."""
        ctx = self._context() if len(self.params.free) == 2 else None
        return None if ctx is None else (ctx.lm2, ctx.lm_tail)

    def grid_costs(self, us: np.ndarray, tol: float) -> np.ndarray:
        """`costs` of the model at the rows of `us` with a B-K series summed to `tol`
        (PreparedModel.at_series_tolerance; the start grid's ranking): in compiled code where the
        model has a compiled form (compiled_lm.make_costs, the same formulas), else in Python."""
        ctx = self._context() if COMPILED else None
        if ctx is not None:
            rows = np.ascontiguousarray(us, dtype=float)
            out = np.empty(rows.shape[0])
            if not ctx.costs(rows, out, self.y, self.w, *ctx.tail(tol)):
                self.evaluations += rows.shape[0]
                return out
        return self.costs(self.shapes(us, self.model.at_series_tolerance(tol)))

    # -------------------------------------------------------------- model values
    def shapes(self, us: np.ndarray, model: PreparedModel | None = None) -> np.ndarray:
        """f(x; p) for the rows of `us` (internal coordinates): (n, m); non-finite values kept.
        `model`: another preparation of the same model and geometry (e.g. the start grid's, with a
        looser series tolerance); None: the problem's own."""
        self.evaluations += us.shape[0]
        kwargs = self.params.model_kwargs(us)
        f = (self.model if model is None else model)(**self._held, **kwargs)
        shape = (self.y.size, us.shape[0])
        return f if getattr(f, "shape", None) == shape else np.broadcast_to(f, shape)

    def stencil(self, us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """f (n, m) and df/du (n, m, p) by central differences, one model call for the batch."""
        us = np.atleast_2d(us)
        m, p = us.shape
        if p == 0:
            return self.shapes(us), np.zeros((self.y.size, m, 0))
        h = H_REL * np.maximum(1.0, np.abs(us))
        up = np.minimum(us + h, self.upper)
        dn = np.maximum(us - h, self.lower)
        rows = [us]
        for j in range(p):
            a, b = us.copy(), us.copy()
            a[:, j], b[:, j] = up[:, j], dn[:, j]
            rows += [a, b]
        f = self.shapes(np.concatenate(rows, axis=0)).reshape(self.y.size, 2 * p + 1, m)
        span = (up - dn).T  # (p, m)
        df = (f[:, 1::2, :] - f[:, 2::2, :]) / np.where(span > 0, span, np.inf)[None, :, :]
        return f[:, 0, :], np.transpose(df, (0, 2, 1))

    def local(
        self, us: np.ndarray, free: np.ndarray | None = None, precise: bool = True
    ) -> tuple[np.ndarray, ...]:
        """(r (m, n), J (m, n, p), cost (m,), H (m, p, p), f (m, n), df/du (m, n, p)) at the rows of
        `us` from one model call: the projected residuals, their Jacobian, the Hessian of the projected
        chi^2, the model and its derivatives in the `free` coordinates (all when None; the others get
        zero columns and rows, and are not evaluated).

        Per row and free coordinate j, steps h_j = H_REL max(1, |u_j|) for J and
        k_j = H2_REL max(1, |u_j|) for H, each shortened at a bound (up a, down b):
            df/du_j = (f(u + a_j e_j) - f(u - b_j e_j)) / (a_j + b_j)        (central where a = b)
            H_jj = 2 ((c(u + a_j e_j) - c_0) / a_j - (c_0 - c(u - b_j e_j)) / b_j) / (a_j + b_j)
            H_jk = (c_jk++ + c_jk-- - c_j+ - c_j- - c_k+ - c_k- + 2 c_0) / (2 k_j k_k)
        (second-step points; the mixed form needs room on both sides, else NaN), with c the projected
        chi^2 at each point: 1 + 4q + q (q - 1) points for q free coordinates (the optimiser uses J^T J
        where H is NaN or not positive definite). precise=False: J from the H points as well (relative
        error ~ k^2 ~ 1e-8, enough to explore), 1 + 2q + q (q - 1) points."""
        m, p = us.shape
        n = self.y.size
        every = free is None or bool(np.all(free))
        cols = slice(None) if every else np.flatnonzero(free)
        q = p if every else cols.size  # type: ignore[union-attr]
        up_mask, dn_mask, pairs = _local_pattern(q, precise)
        uc = us if every else us[:, cols]
        lo, hi = (self.lower, self.upper) if every else (self.lower[cols], self.upper[cols])
        mag = np.maximum(1.0, np.abs(uc))
        if precise:  # (m, 2q): J steps, H steps
            h = np.concatenate([H_REL * mag, H2_REL * mag], axis=1)
            uu, lo, hi = np.concatenate([uc, uc], axis=1), np.concatenate([lo, lo]), np.concatenate([hi, hi])
        else:
            h, uu = H2_REL * mag, uc
        a = np.minimum(uu + h, hi) - uu  # >= 0
        b = uu - np.maximum(uu - h, lo)
        n_pts = up_mask.shape[0]
        delta = up_mask[:, None, :] * a[None] - dn_mask[:, None, :] * b[None]  # (n_pts, m, 2q | q)
        if precise:
            delta = delta[:, :, :q] + delta[:, :, q:]
        jo, ho = 1, (1 + 2 * q if precise else 1)  # rows of the J and of the H axis points
        hc = q if precise else 0  # columns of the H steps in a, b
        if every:
            pts = us[None] + delta
        else:
            pts = np.repeat(us[None], n_pts, axis=0)
            pts[:, :, cols] += delta
        f = self.shapes(pts.reshape(n_pts * m, p))  # (n, n_pts * m), point-major columns
        fin = np.isfinite(f)
        good = fin.all(axis=0)
        if not good.all():
            f = np.where(fin, f, 0.0)
        den = self.w2 @ (f * f)
        sc = np.divide(self.w2y @ f, den, out=np.zeros_like(den), where=den > 0)
        res = self.w[:, None] * (self.y[:, None] - sc * f)  # (n, n_pts * m)
        c = np.einsum("ij,ij->j", res, res)
        c = np.where(good & np.isfinite(c), c, BAD_COST).reshape(n_pts, m)
        f3 = f.reshape(n, n_pts, m)
        f0, s0 = f3[:, 0, :], sc[:m]
        span = (a[:, :q] + b[:, :q]).T  # (q, m)
        dfq = (f3[:, jo : jo + q, :] - f3[:, jo + q : jo + 2 * q, :]) / np.where(span > 0, span, np.inf)[None]
        dfq = np.transpose(dfq, (2, 0, 1))  # (m, n, q)
        den0 = np.where(den[:m] > 0, den[:m], 1.0)
        wf0 = (self.w2[:, None] * f0).T  # (m, n)
        ds = (np.einsum("n,mnq->mq", self.w2y, dfq) - 2.0 * s0[:, None] * np.einsum("mn,mnq->mq", wf0, dfq))
        ds /= den0[:, None]
        jq = -self.w[None, :, None] * (s0[:, None, None] * dfq + f0.T[:, :, None] * ds[:, None, :])
        ok = np.isfinite(jq).all(axis=(1, 2))
        cost = np.where(ok, c[0], BAD_COST)
        if not ok.all():
            jq = np.where(ok[:, None, None], jq, 0.0)
        if every:
            jac, dfull = jq, dfq
        else:
            jac, dfull = np.zeros((m, n, p)), np.zeros((m, n, p))
            jac[:, :, cols], dfull[:, :, cols] = jq, dfq
        r = res[:, :m].T
        c0 = c[0]
        cu, cd = c[ho : ho + q], c[ho + q : ho + 2 * q]
        at, bt = a[:, hc:].T, b[:, hc:].T  # (q, m)
        room = (at > 0) & (bt > 0)
        sa, sb = np.where(room, at, 1.0), np.where(room, bt, 1.0)
        diag = np.where(room, 2.0 * ((cu - c0) / sa - (c0 - cd) / sb) / (sa + sb), np.nan).T  # (m, q)
        if q == 1:
            hq = diag[:, :, None]
        else:
            hq = np.empty((m, q, q))
            idx = np.arange(q)
            hq[:, idx, idx] = diag
        sym = at == bt
        base = ho + 2 * q
        for t, (j, k) in enumerate(pairs):
            pp, mm = c[base + 2 * t], c[base + 2 * t + 1]
            ok_jk = room[j] & room[k] & sym[j] & sym[k]
            v = (pp + mm - cu[j] - cd[j] - cu[k] - cd[k] + 2.0 * c0) / (2.0 * sa[j] * sa[k])
            hq[:, j, k] = hq[:, k, j] = np.where(ok_jk, v, np.nan)
        if every:
            hess = hq
        else:
            hess = np.zeros((m, p, p))
            hess[:, cols[:, None], cols[None, :]] = hq  # type: ignore[index]
        return r, jac, cost, hess, np.array(f0.T), dfull

    # -------------------------------------------------------------- projection
    def scales(self, f: np.ndarray) -> np.ndarray:
        """Profiled scale per column of f (n, m)."""
        den = self.w2 @ (f * f)
        num = self.w2y @ f
        return np.divide(num, den, out=np.zeros_like(num), where=den > 0)

    def costs(self, f: np.ndarray) -> np.ndarray:
        """chi^2 with the scale profiled out, per column; BAD_COST for non-finite models."""
        if math.isfinite(float(f.sum())):  # every value finite (an overflow of the sum: the masked path)
            r = self.wcol * (self.ycol - self.scales(f) * f)
            c = np.sum(r * r, axis=0)
            return c if math.isfinite(float(c.sum())) else np.where(np.isfinite(c), c, BAD_COST)
        finite = np.isfinite(f)
        fz = np.where(finite, f, 0.0)
        r = self.wcol * (self.ycol - self.scales(fz) * fz)
        c = np.sum(r * r, axis=0)
        return np.where(np.all(finite, axis=0) & np.isfinite(c), c, BAD_COST)


@dataclass
class Solution:
    """The best start's optimum: internal coordinates, chi^2, convergence and a message."""

    u: np.ndarray
    cost: float
    converged: bool
    message: str
    iterations: int
    f: np.ndarray | None = None  # the model (n,) and df/du (n, p) at u from the precise stencil, if any
    df: np.ndarray | None = None


def solve(
    prob: Problem,
    starts: np.ndarray,
    tol: float,
    max_iterations: int,
    profile: int | None = None,
    profile_starts: np.ndarray | None = None,
    brackets: np.ndarray | None = None,
) -> Solution:
    """Multistart Levenberg-Marquardt (module docstring): every row of `starts` is refined at once
    to EXPLORE_TOL (enough to tell which basin each start lies in), then the best one to `tol`; both
    with the Hessian of the projected chi^2 where it is positive definite (quadratic convergence
    also where the residuals are not small; Gauss-Newton curvature alone lets a start on a ridge
    look converged before the start in the right basin).

    profile, profile_starts: a coarse chi^2 profile along coordinate `profile`: each row of
    `profile_starts` is refined with that coordinate held at its value; the rows that bracket a local
    minimum of the profile (`profile_brackets`: the basins along it) then join `starts`, freed. A
    weakly determined parameter (n with few valid angles) has several basins, and a start whose
    other coordinates are far off walks out of its own.

    One free coordinate (and no profile): `newton_1d` instead, every start inside its bracket
    (`brackets` (m, 2), internal coordinates; None: the bounds)."""
    with np.errstate(all="ignore"):  # non-finite trial models are costed BAD_COST, not warned about
        if np.shape(starts)[-1] == 1 and (profile_starts is None or len(profile_starts) == 0):
            return newton_1d(prob, starts, tol, max_iterations, brackets)
        return _solve(prob, starts, tol, max_iterations, profile, profile_starts)


def _solve(
    prob: Problem,
    starts: np.ndarray,
    tol: float,
    max_iterations: int,
    profile: int | None,
    profile_starts: np.ndarray | None,
) -> Solution:
    u = _inside(np.atleast_2d(np.asarray(starts, dtype=float)), prob.lower, prob.upper)
    explore = max(tol, EXPLORE_TOL)
    it0 = 0
    if u.shape[0] == 1 and (profile_starts is None or len(profile_starts) == 0):  # one basin: no exploring
        explore = tol
    if profile is not None and profile_starts is not None and len(profile_starts) and u.shape[1] > 1:
        fix = np.zeros(u.shape[1], dtype=bool)
        fix[profile] = True
        up = _inside(np.asarray(profile_starts, dtype=float), prob.lower, prob.upper)
        coarse = max(tol, PROFILE_TOL)
        up, cp, _, it0, _ = _levenberg_marquardt(
            prob, up, coarse, max_iterations, fix=fix, budget=False, precise=False
        )
        picked = profile_brackets(up[:, profile], cp)
        home = int(np.argmin(np.abs(up[:, profile] - prob.home[profile])))  # the default's value
        picked = np.union1d(picked, [home]) if cp[home] < BAD_COST else picked
        u = np.concatenate([u, up[picked]], axis=0)
    u, cost, conv, it1, state = _levenberg_marquardt(prob, u, explore, max_iterations, precise=explore <= tol)
    it1 += it0
    best = int(np.argmin(cost))
    ties = np.flatnonzero(cost <= cost[best] + TIE * (1.0 + cost[best]))
    if ties.size > 1:  # equal chi^2 (a flat direction): the optimum nearest the registry defaults
        best = int(ties[np.argmin(np.sum((u[ties] - prob.home) ** 2, axis=1))])
    if not cost[best] < BAD_COST:
        return Solution(u[best].copy(), float(cost[best]), False, "the model is not finite at any start", it1)
    exact = state[6]
    it2 = 0
    if explore > tol:
        keep = slice(best, best + 1)
        u, cost, conv, it2, state = _levenberg_marquardt(  # precise J from its first trial step on
            prob, u[keep], tol, max_iterations, tuple(x[keep] for x in state)
        )
        best, exact = 0, state[6]
    ok = bool(conv[best])
    msg = "converged" if ok else f"iteration limit ({max_iterations}) reached"
    f, df = (state[4][best].copy(), state[5][best].copy()) if exact[best] else (None, None)
    return Solution(u[best].copy(), float(cost[best]), ok, msg, it1 + it2, f, df)


def _profile_1d(prob: Problem, us: list[float]) -> tuple[list[tuple[float, float, float]], np.ndarray]:
    """Per value u of the one free coordinate in `us`: (chi^2, d chi^2/du, d^2 chi^2/du^2) of the
    projected problem, and the model values f (n, 5 m) at the points u, u + a1, u - b1, u + a2,
    u - b2 of every u (columns 5 j .. 5 j + 4), from one model call: steps H_REL max(1, |u|) (a1,
    b1: the slope and df/du) and H2_REL max(1, |u|) (a2, b2: the curvature), each shortened at a
    bound,
        c' = (c(u + a1) - c(u - b1)) / (a1 + b1),
        c'' = 2 ((c(u + a2) - c) / a2 - (c - c(u - b2)) / b2) / (a2 + b2)   (NaN at a bound).
    A u where the model is not finite at any of its points costs BAD_COST (slope 0). Python
    floats: the multistart has a few starts, and numpy's per-call overhead would dominate."""
    lo, hi = float(prob.lower[0]), float(prob.upper[0])
    pts: list[float] = []
    for u in us:
        mag = max(1.0, abs(u))
        h1, h2 = H_REL * mag, H2_REL * mag
        pts += [u, min(u + h1, hi), max(u - h1, lo), min(u + h2, hi), max(u - h2, lo)]
    f = prob.shapes(np.array(pts)[:, None])  # (n, 5 m)
    clean = bool(np.isfinite(f).all())
    fz = f if clean else np.where(np.isfinite(f), f, 0.0)
    den = prob.w2 @ (fz * fz)
    sc = np.divide(prob.w2y @ fz, den, out=np.zeros_like(den), where=den > 0)
    res = prob.wy - prob.wcol * (sc * fz)
    c = np.einsum("ij,ij->j", res, res)
    if not clean:
        c = np.where(np.isfinite(f).all(axis=0), c, np.inf)
    cs = c.tolist()
    out: list[tuple[float, float, float]] = []
    for j in range(len(us)):
        u0, u1, u2, u3, u4 = pts[5 * j : 5 * j + 5]
        c0, c1, c2, c3, c4 = cs[5 * j : 5 * j + 5]
        if not all(math.isfinite(x) for x in (c0, c1, c2, c3, c4)):
            out.append((BAD_COST, 0.0, math.nan))
            continue
        a, b = u3 - u0, u0 - u4
        curv = 2.0 * ((c3 - c0) / a - (c0 - c4) / b) / (a + b) if a > 0 and b > 0 else math.nan
        out.append((c0, (c1 - c2) / (u1 - u2), curv))
    return out, f


def newton_1d(
    prob: Problem, starts: np.ndarray, tol: float, max_iterations: int, brackets: np.ndarray | None = None
) -> Solution:
    """The multistart of a problem with one free coordinate u: every start refined by Newton's
    method on the projected chi^2 c(u) (`_profile_1d`: one model call per iteration for all
    starts), safeguarded by a bracket of the start's basin (`brackets` (m, 2), e.g. its grid
    neighbours; None: the bounds) that every iteration narrows by the sign of c' (the minimum lies
    downhill). Per start and iteration: the Newton point u - c'/c'' where c'' > 0 and it lies
    inside the bracket, else the bound where the Newton point lies beyond one (once per start), else
    the midpoint towards the bracket's downhill end; a trial that does not lower c is rejected and
    becomes that end. Converged (as `_levenberg_marquardt`): a step <= tol
    relative, a zero slope or cost, a predicted decrease c'^2 / (2 c'') <= tol / 100 relative, or an
    accepted step whose actual and predicted relative decreases are both <= tol; a start at a bound
    whose slope points outwards stops there. The best start (ties: nearest the registry defaults)
    is the solution, with f and df/du at it (the H_REL points) for the covariance."""
    lo, hi = float(prob.lower[0]), float(prob.upper[0])
    u = [min(max(float(x), lo), hi) for x in np.asarray(starts, dtype=float).reshape(-1)]
    m = len(u)
    if brackets is None:
        b_lo, b_hi = [lo] * m, [hi] * m
    else:
        br = np.asarray(brackets, dtype=float).reshape(m, 2).tolist()
        b_lo = [max(min(x[0], v), lo) for x, v in zip(br, u, strict=True)]
        b_hi = [min(max(x[1], v), hi) for x, v in zip(br, u, strict=True)]
    state, fcols = _profile_1d(prob, u)
    cols = [fcols[:, 5 * j : 5 * j + 3] for j in range(m)]  # f at u, u + a1, u - b1 per start
    converged = [False] * m
    projected = [False] * m  # tried the bound the Newton point lay beyond (once per start)
    active = [st[0] < BAD_COST for st in state]
    it = 0
    while any(active) and it < max_iterations:
        it += 1
        trial: list[int] = []
        targets: list[float] = []
        preds: list[float] = []
        for j in range(m):
            if not active[j]:
                continue
            c0, g, h = state[j]
            uj = u[j]
            if g > 0:
                b_hi[j] = min(b_hi[j], uj)
            elif g < 0:
                b_lo[j] = max(b_lo[j], uj)
            newton = h > 0  # False for NaN
            t = uj - g / h if newton else math.nan
            if not (newton and b_lo[j] < t < b_hi[j]):
                end = b_lo[j] if g > 0 else b_hi[j]
                beyond = newton and (t <= end if g > 0 else t >= end)
                if beyond and end in (lo, hi) and not projected[j]:  # the Newton point lies past a bound
                    t, projected[j] = end, True
                else:
                    t = 0.5 * (uj + end)
            pred = 0.5 * g * g / h if newton else math.inf
            if abs(t - uj) <= tol * (abs(uj) + tol) or g == 0.0 or c0 == 0.0 or pred <= 1e-2 * tol * c0:
                converged[j], active[j] = True, False
                continue
            trial.append(j)
            targets.append(t)
            preds.append(pred)
        if not trial:
            break
        new, fcols = _profile_1d(prob, targets)
        for k, j in enumerate(trial):
            ct = new[k][0]
            c0, t = state[j][0], targets[k]
            if ct <= c0:
                u[j], state[j] = t, new[k]
                cols[j] = fcols[:, 5 * k : 5 * k + 3]
                if c0 - ct <= tol * c0 and preds[k] <= tol * c0:
                    converged[j], active[j] = True, False
            elif t > u[j]:
                b_hi[j] = min(b_hi[j], t)
            else:
                b_lo[j] = max(b_lo[j], t)
    cost = np.array([st[0] for st in state])
    best = int(np.argmin(cost))
    ties = np.flatnonzero(cost <= cost[best] + TIE * (1.0 + cost[best]))
    if ties.size > 1:  # equal chi^2 (a flat direction): the optimum nearest the registry defaults
        best = int(ties[np.argmin(np.abs(np.asarray(u)[ties] - prob.home[0]))])
    ub = np.array([u[best]])
    if not cost[best] < BAD_COST:
        return Solution(ub, float(cost[best]), False, "the model is not finite at any start", it)
    ok = converged[best]
    msg = "converged" if ok else f"iteration limit ({max_iterations}) reached"
    fb = cols[best]
    h1 = H_REL * max(1.0, abs(u[best]))
    lo_u, hi_u = max(u[best] - h1, lo), min(u[best] + h1, hi)
    df = (fb[:, 1] - fb[:, 2]) / (hi_u - lo_u)
    return Solution(ub, float(cost[best]), ok, msg, it, fb[:, 0].copy(), df[:, None])


def profile_brackets(held: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """Indices of the points of a coarse chi^2 profile (values `held`, chi^2 `cost`) that bracket its
    local minima: each point no neighbour in the held value undercuts and some neighbour exceeds
    (not inside a plateau), and its neighbours on both sides (the profile's minimum lies between
    them; points at the same held value: the best one)."""
    ok = np.flatnonzero(cost < BAD_COST)
    if ok.size == 0:
        return ok
    order = ok[np.lexsort((cost[ok], held[ok]))]
    first = np.concatenate([[True], held[order][1:] != held[order][:-1]])
    order = order[first]  # the best point per held value
    c = cost[order]
    left = np.concatenate([[np.inf], c[:-1]])
    right = np.concatenate([c[1:], [np.inf]])
    strict = ((c < left) & (left < BAD_COST)) | ((c < right) & (right < BAD_COST))  # not in a plateau
    low = (c <= left) & (c <= right) & strict
    if not low.any():
        low = c == c.min()
    bracket = low | np.concatenate([low[1:], [False]]) | np.concatenate([[False], low[:-1]])
    return order[bracket]


def _levenberg_marquardt(
    prob: Problem,
    u: np.ndarray,
    tol: float,
    max_iterations: int,
    state: tuple[np.ndarray, ...] | None = None,
    fix: np.ndarray | None = None,
    budget: bool = True,
    precise: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, tuple[np.ndarray, ...]]:
    """Batched Levenberg-Marquardt with Nielsen's damping update; (u, cost, converged, iterations,
    state) where state = (r, J, cost, Hessian, f, df/du, precise?) at u lets a later run continue
    without re-evaluating (and the covariance use the precise f, df/du of the last accepted step).

    Per start: solve (A + lam D) d = -J^T r (D = diag(A), coordinates at a bound whose descent
    points outwards frozen), try u + d clipped to the bounds; the gain ratio rho = actual /
    predicted decrease sets lam (accepted: lam * max(1/10, 1 - (2 rho - 1)^3); rejected: lam * nu,
    nu doubling); the curvature A is the Hessian of the projected chi^2 / 2 where it is positive
    definite on the coordinates that move, else J^T J. Converged: an accepted step whose actual and
    predicted relative decreases are both <= tol, or, without evaluating the trial, a relative step
    <= tol, a scaled gradient <= tol, a predicted relative decrease <= tol / 100, or a zero cost.
    Once one start has converged the others get EXTRA_ITERATIONS more; after that a
    start goes on only while the minimum of its local quadratic model (cost - g^T A^-1 g) lies below
    the converged cost (`budget`; off, every start runs to convergence). `fix`: coordinates held
    where they are (not differentiated: the stencil covers the free ones only). A rejected step is
    also shortened for the next try by the minimum of the parabola through the cost and slope at u
    and the cost at the trial (factor 0.1 .. 0.5). precise: J at the precise step (`Problem.local`)."""
    if u.shape[1] == 2 and TWO_IN_FLOATS:
        ctx = prob.compiled() if COMPILED else None
        if ctx is not None:
            out = _levenberg_marquardt_compiled(prob, ctx, u, tol, max_iterations, state, fix, budget,
                                                precise)
            if out is not None:
                return out
        return _levenberg_marquardt_2(prob, u, tol, max_iterations, state, fix, budget, precise)
    lo, hi = prob.lower, prob.upper
    m, p = u.shape
    u = u.copy()
    free = None if fix is None else ~fix
    if state is None:
        r, jac, cost, hess, f0, df = prob.local(u, free, precise)
        exact = np.full(m, precise and fix is None)
    else:  # (r, jac, cost, hess, f, df, exact) at u from a previous run
        r, jac, cost, hess, f0, df, exact = (x.copy() for x in state)
    lam = np.full(m, 1e-3)
    shrink = np.ones(m)
    nu = np.full(m, 2.0)
    active = cost < BAD_COST
    converged = np.zeros(m, dtype=bool)
    eye = np.eye(p)
    it = 0
    first_done: int | None = None
    bottom = np.full(m, -np.inf)
    while active.any() and it < max_iterations:
        it += 1
        idx = np.flatnonzero(active)
        if idx.size == m:
            J, rr, ui, c0, hh = jac, r, u.copy(), cost.copy(), hess
        else:
            J, rr, ui, c0, hh = jac[idx], r[idx], u[idx], cost[idx], hess[idx]
        g = np.einsum("mnp,mn->mp", J, rr)  # gradient of cost / 2
        gn = np.einsum("mnp,mnq->mpq", J, J)
        low, high = ui <= lo, ui >= hi
        if fix is None and not (low.any() or high.any()):
            A = _curvature(gn, 0.5 * hh, None)
            held = 0.0
        else:  # frozen: held coordinates and those at a bound whose descent points outwards
            frozen = (low & (g > 0)) | (high & (g < 0))
            if fix is not None:
                frozen |= fix[None, :]
            keep = ~frozen
            A = _curvature(gn, 0.5 * hh, keep)
            g = np.where(frozen, 0.0, g)
            A = np.where(keep[:, :, None] & keep[:, None, :], A, 0.0)
            held = np.where(keep, 0.0, 1.0)[:, :, None] * eye
        d = np.diagonal(A, axis1=1, axis2=2)
        dscale = np.maximum(d, 1e-12 * np.maximum(d.max(axis=1, keepdims=True), 1e-300))
        gnorm = np.max(np.abs(g) / np.sqrt(dscale), axis=1) / np.sqrt(np.maximum(c0, 1e-300))
        if p == 1:  # the same two solves as scalars
            a1 = A[:, 0, 0] + (held if np.isscalar(held) else held[:, 0, 0])
            step = -g / (a1 + lam[idx] * dscale[:, 0])[:, None]
            bottom[idx] = c0 - g[:, 0] ** 2 / (a1 + 1e-12 * dscale[:, 0])
        else:
            step, bottom[idx] = _damped_step(A, g, dscale, lam[idx], held, eye, c0)
        trial = np.clip(ui + shrink[idx, None] * step, lo, hi)
        step = trial - ui
        moved = np.max(np.abs(step) / (np.abs(ui) + tol), axis=1) if p else np.zeros(idx.size)
        pred = -(2.0 * np.sum(g * step, axis=1) + np.einsum("mp,mpq,mq->m", step, A, step))
        # converged before the trial is evaluated: a tiny step, gradient or predicted decrease
        stop = (moved <= tol) | (gnorm <= tol) | (c0 == 0.0) | ((pred >= 0) & (pred <= 1e-2 * tol * c0))
        if stop.any():
            converged[idx[stop]] = True
            active[idx[stop]] = False
            go = ~stop
            if not go.any():
                continue
            idx, ui, c0, g, A, step, trial, pred = (x[go] for x in (idx, ui, c0, g, A, step, trial, pred))
        rt, jt_new, ct, ht, ft, dft = prob.local(trial, free, precise)
        actual = c0 - ct
        better = ct < c0
        rho = np.where(pred > 0, actual / np.where(pred > 0, pred, 1.0), 0.0)
        done = better & (actual <= tol * c0) & (pred <= tol * c0)
        acc = idx[better]
        u[acc], r[acc], jac[acc], cost[acc] = trial[better], rt[better], jt_new[better], ct[better]
        hess[acc], f0[acc], df[acc], exact[acc] = ht[better], ft[better], dft[better], precise and fix is None
        lam[acc] *= np.maximum(0.1, 1.0 - (2.0 * rho[better] - 1.0) ** 3)
        nu[acc] = 2.0
        rej = idx[~better]
        lam[rej] *= nu[rej]
        nu[rej] *= 2.0
        # quadratic interpolation along the rejected step: c(t) = c0 + t gd + t^2 (ct - c0 - gd)
        gd = 2.0 * np.sum(g * step, axis=1)[~better]
        curv = (ct - c0)[~better] - gd
        tstar = np.where(curv > 0, -gd / (2.0 * np.where(curv > 0, curv, 1.0)), 0.5)
        shrink[rej] = np.clip(tstar, 0.1, 0.5)
        shrink[acc] = np.minimum(1.0, 2.0 * shrink[acc])  # regrown after accepted steps
        done |= nu[idx] > 2.0**40
        converged[idx[done]] = True
        active[idx[done]] = False
        if budget and converged.any():  # once one start has converged, the others get a budget
            first_done = it if first_done is None else first_done
            if it - first_done >= EXTRA_ITERATIONS:  # then go on only where the local model reaches below
                best = np.min(np.where(converged, cost, np.inf))
                active &= bottom < best * (1.0 - 1e-6)
    return u, cost, converged, it, (r, jac, cost, hess, f0, df, exact)


def compiled_targets() -> list[Any]:
    """The compiled solver (analysis/aot.Target) of every distinct compiled form of the registry,
    with this module's constants: what the install step (``python -m analysis.prebuild``) builds, so that
    no fit pays the build (compiled.py: 25-35 s of CPU once per installation and form)."""
    from analysis.fitting.compiled import target
    from analysis.models import REGISTRY

    forms = {(s.compiled.module, s.compiled.function): s.compiled for s in REGISTRY.values() if s.compiled}
    constants = (BAD_COST, EXTRA_ITERATIONS, H_REL, H2_REL)
    return [target(form, constants) for form in forms.values()]


def _levenberg_marquardt_compiled(
    prob: Problem,
    ctx: tuple[Any, tuple[Any, ...]],
    u: np.ndarray,
    tol: float,
    max_iterations: int,
    state: tuple[np.ndarray, ...] | None,
    fix: np.ndarray | None,
    budget: bool,
    precise: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, tuple[np.ndarray, ...]] | None:
    """`_levenberg_marquardt_2` as one call of the compiled solver (compiled.py, compiled_lm.py: the
    same steps with the model's compiled form); the same return value, or None where the model
    reported an error (the Python path then raises it)."""
    lm2, tail = ctx
    m, n = u.shape[0], prob.y.size
    U = np.array(u, dtype=float, order="C")
    if state is None:
        C, H = np.empty(m), np.empty((m, 2, 2))
        R, J, F0, DF = np.empty((m, n)), np.empty((m, n, 2)), np.empty((m, n)), np.empty((m, n, 2))
        EX = np.empty(m, dtype=bool)
    else:
        R, J, C, H, F0, DF = (np.array(x, dtype=float, order="C") for x in state[:6])
        EX = np.array(state[6], dtype=bool)
    conv = np.zeros(m, dtype=bool)
    info = np.zeros(3, dtype=np.int64)
    fixed = np.zeros(2, dtype=bool) if fix is None else np.array(fix, dtype=bool)
    it = lm2(U, C, H, R, J, F0, DF, EX, conv, info, state is not None, fixed, fix is not None, budget,
             precise, float(tol), int(max_iterations), prob.y, prob.w, prob.lower, prob.upper, *tail)
    if info[2]:
        return None
    prob.evaluations += int(info[1])
    return U, C, conv, int(it), (R, J, C, H, F0, DF, EX)


def _stencil_2(
    prob: Problem, us: list[list[float]], fc: list[int], precise: bool
) -> tuple[Any, ...]:
    """`Problem.local` for two coordinates (the same points, steps and formulas) with the per-start
    bookkeeping in Python floats, at the rows `us` (Python floats): (r (m, n), J (m, n, 2),
    cost [m], H [m][2][2], f (m, n), df/du (m, n, 2), g = J^T r [m][2], J^T J [m][2][2]); `fc` the
    free coordinates (one or both). The points are laid out per start (centre, [J steps up, down,]
    H steps up, down, [both H steps up, both down]); the steps and points in Python floats (the
    same IEEE operations as the array code), the finiteness masks only where something is not
    finite, J^T r and J^T J in one call each for the batch (the optimiser needs no others)."""
    m = len(us)
    n = prob.y.size
    q = len(fc)
    lo, hi = prob.lower_list, prob.upper_list
    ho = 1 + 2 * q if precise else 1
    pts: list[list[float]] = []
    a_l: list[list[float]] = []  # the H steps up and down per start and free coordinate
    b_l: list[list[float]] = []
    spans: list[list[float]] = []  # the J steps' spans
    wide = True  # every span > 0
    for row in us:
        ah, bh, aj, bj = [], [], [], []
        for j in fc:
            x = row[j]
            mag = max(1.0, abs(x))
            ah.append(min(x + H2_REL * mag, hi[j]) - x)
            bh.append(x - max(x - H2_REL * mag, lo[j]))
            if precise:
                aj.append(min(x + H_REL * mag, hi[j]) - x)
                bj.append(x - max(x - H_REL * mag, lo[j]))
        ja, jb = (aj, bj) if precise else (ah, bh)
        span = [ja[t] + jb[t] for t in range(q)]
        wide = wide and all(s > 0 for s in span)
        a_l.append(ah)
        b_l.append(bh)
        spans.append(span)
        pts.append(row)
        u0, u1 = row
        for up, dn in ((ja, jb), (ah, bh)) if precise else ((ah, bh),):
            for t, j in enumerate(fc):  # x + a, as the array code
                pts.append([u0 + up[t], u1] if j == 0 else [u0, u1 + up[t]])
            for t, j in enumerate(fc):  # x + (-b)
                pts.append([u0 + (-dn[t]), u1] if j == 0 else [u0, u1 + (-dn[t])])
        if q == 2:
            pts.append([row[0] + ah[0], row[1] + ah[1]])
            pts.append([row[0] + (-bh[0]), row[1] + (-bh[1])])
    npts = len(pts) // m
    f = prob.shapes(np.array(pts))  # (n, m npts), start-major columns
    clean = math.isfinite(float(f.sum()))  # a non-finite value makes the sum so (an overflow: a false alarm)
    if not clean:
        fin = np.isfinite(f)
        clean = bool(fin.all())
        if not clean:
            good = fin.all(axis=0)
            f = np.where(fin, f, 0.0)
    den = prob.w2 @ (f * f)
    positive = bool(den.min() > 0)
    if positive:  # np.divide's values where den > 0, without its masked form
        sc = (prob.w2y @ f) / den
    else:
        sc = np.divide(prob.w2y @ f, den, out=np.zeros_like(den), where=den > 0)
    res = prob.wcol * (prob.ycol - sc * f)
    c = prob.ones @ (res * res)
    if not clean:
        c = np.where(good & np.isfinite(c), c, BAD_COST)
    elif not math.isfinite(float(c.sum())):
        c = np.where(np.isfinite(c), c, BAD_COST)
    f3 = f.reshape(n, m, npts)
    f0 = f3[:, :, 0]  # (n, m)
    s0 = sc[::npts]
    span_a = np.array(spans)  # (m, q)
    if not wide:
        span_a = np.where(span_a > 0, span_a, np.inf)
    dfq = (f3[:, :, 1 : 1 + q] - f3[:, :, 1 + q : 1 + 2 * q]) / span_a  # (n, m, q)
    d0 = den[::npts]
    den0 = d0 if positive else np.where(d0 > 0, d0, 1.0)
    # ds*/du = (sum(w^2 y df) - 2 s* sum(w^2 f df)) / sum(w^2 f^2), per start and coordinate
    coef = (prob.w2ycol - (2.0 * s0) * (prob.w2col * f0)) / den0  # (n, m)
    ds = prob.ones @ (coef[:, :, None] * dfq).reshape(n, m * q)
    jq = prob.negwcol3 * (s0[:, None] * dfq + f0[:, :, None] * ds.reshape(m, q))  # (n, m, q)
    cl = c.reshape(m, npts).tolist()
    cost = [cc[0] for cc in cl]
    if not math.isfinite(float(jq.sum())):
        ok = np.isfinite(jq).all(axis=(0, 2))
        cost = np.where(ok, np.array(cost), BAD_COST).tolist()
        jq = np.where(ok[None, :, None], jq, 0.0)
    if q == 2:
        jac, dfull = jq, dfq
    else:
        jac, dfull = np.zeros((n, m, 2)), np.zeros((n, m, 2))
        jac[:, :, fc[0]], dfull[:, :, fc[0]] = jq[:, :, 0], dfq[:, :, 0]
    r = res[:, ::npts]  # (n, m)
    nan = math.nan
    hl = []
    for s in range(m):
        cc = cl[s]
        c0 = cc[0]
        a_s, b_s = a_l[s], b_l[s]
        h = [[0.0, 0.0], [0.0, 0.0]]
        for t, j in enumerate(fc):
            a, b = a_s[t], b_s[t]
            h[j][j] = (2.0 * ((cc[ho + t] - c0) / a - (c0 - cc[ho + q + t]) / b) / (a + b)
                       if a > 0 and b > 0 else nan)
        if q == 2:
            a0, a1, b0, b1 = a_s[0], a_s[1], b_s[0], b_s[1]
            room = a0 > 0 and b0 > 0 and a1 > 0 and b1 > 0
            h[0][1] = h[1][0] = ((cc[ho + 4] + cc[ho + 5] - cc[ho] - cc[ho + 2] - cc[ho + 1] - cc[ho + 3]
                                  + 2.0 * c0) / (2.0 * a0 * a1)
                                 if room and a0 == b0 and a1 == b1 else nan)
        hl.append(h)
    jm = jac.transpose(1, 0, 2)  # (m, n, 2)
    jmt = jac.transpose(1, 2, 0)  # (m, 2, n)
    gl = (jmt @ r.T[:, :, None])[:, :, 0].tolist()
    nl = (jmt @ jm).tolist()
    return r.T, jm, cost, hl, f0.T, dfull.transpose(1, 0, 2), gl, nl


def _levenberg_marquardt_2(
    prob: Problem,
    u: np.ndarray,
    tol: float,
    max_iterations: int,
    state: tuple[np.ndarray, ...] | None = None,
    fix: np.ndarray | None = None,
    budget: bool = True,
    precise: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, tuple[np.ndarray, ...]]:
    """`_levenberg_marquardt` for two coordinates, step by step the same algorithm, with the
    per-start arithmetic (curvature choice, the damped 2 x 2 solve, trial, gain ratio, damping)
    and the per-start state (coordinates, cost, gradient, J^T J, Hessian) in Python floats and the
    stencil from `_stencil_2`: for the few starts of a multistart numpy's per-call overhead cost
    more than the model (module docstring). The arrays (r, J, f, df/du) are kept per start as rows
    of the stencil batch they came from and stacked once at the end."""
    lo, hi = prob.lower_list, prob.upper_list
    m = u.shape[0]
    U = np.asarray(u, dtype=float).tolist()
    fixed = [False, False] if fix is None else [bool(x) for x in fix]
    fc = [j for j in range(2) if not fixed[j]]
    if state is None:
        rb, jb, C, H, fb, dfb, G, NN = _stencil_2(prob, U, fc, precise)
        R, J, F0, DF = list(rb), list(jb), list(fb), list(dfb)
        EX = [precise and fix is None] * m
    else:
        r0, j0, c0a, h0, f00, df0, ex0 = state
        R, J, F0, DF = list(r0), list(j0), list(f00), list(df0)
        C, H, EX = np.asarray(c0a, dtype=float).tolist(), np.asarray(h0).tolist(), np.asarray(ex0).tolist()
        G = np.einsum("mnp,mn->mp", j0, r0).tolist()
        NN = np.einsum("mnp,mnq->mpq", j0, j0).tolist()
    lam, shrink, nu = [1e-3] * m, [1.0] * m, [2.0] * m
    active = [c < BAD_COST for c in C]
    converged = [False] * m
    bottom = [-math.inf] * m
    it = 0
    first_done: int | None = None
    while any(active) and it < max_iterations:
        it += 1
        idx = [s for s in range(m) if active[s]]
        bounded = fix is not None
        if not bounded:
            lo0, lo1, hi0, hi1 = lo[0], lo[1], hi[0], hi[1]
            for s in idx:
                x0, x1 = U[s]
                if x0 <= lo0 or x0 >= hi0 or x1 <= lo1 or x1 >= hi1:
                    bounded = True
                    break
        trial_rows: list[int] = []
        trials: list[list[float]] = []
        info: list[tuple[float, float]] = []  # (predicted decrease, g . step) per trial
        for s in idx:
            g, gn, h, ui, c0 = G[s], NN[s], H[s], U[s], C[s]
            hh = [[0.5 * h[0][0], 0.5 * h[0][1]], [0.5 * h[1][0], 0.5 * h[1][1]]]
            if not bounded:
                keep = _KEEP_BOTH
                A = hh if _pd_closed(hh) else gn
            else:
                frozen = [fixed[j] or (ui[j] <= lo[j] and g[j] > 0) or (ui[j] >= hi[j] and g[j] < 0)
                          for j in range(2)]
                keep = [not x for x in frozen]
                A = hh if _pd_kept(hh, keep) else gn
                g = [0.0 if frozen[j] else g[j] for j in range(2)]
                A = [[A[i][j] if keep[i] and keep[j] else 0.0 for j in range(2)] for i in range(2)]
            # the damped and the undamped 2 x 2 solves ((A + diag(damp) + diag(held))^-1 g), the trial,
            # its length and the predicted decrease, as scalars
            a00, a01, a10, a11 = A[0][0], A[0][1], A[1][0], A[1][1]
            g0, g1 = g[0], g[1]
            h0, h1 = (0.0 if keep[0] else 1.0), (0.0 if keep[1] else 1.0)
            tiny = 1e-12 * max(max(a00, a11), 1e-300)
            ds0, ds1 = max(a00, tiny), max(a11, tiny)
            gnorm = max(abs(g0) / math.sqrt(ds0), abs(g1) / math.sqrt(ds1)) / math.sqrt(max(c0, 1e-300))
            ls = lam[s]
            p00, p11 = a00 + ls * ds0 + h0, a11 + ls * ds1 + h1
            q00, q11 = a00 + 1e-12 * ds0 + h0, a11 + 1e-12 * ds1 + h1
            det1, det2 = p00 * p11 - a01 * a10, q00 * q11 - a01 * a10
            if det1 == 0.0 or not math.isfinite(det1) or det2 == 0.0 or not math.isfinite(det2):
                # singular: a damped gradient step, no bound on the minimum
                st0, st1 = -g0 / (ds0 * (1.0 + ls)), -g1 / (ds1 * (1.0 + ls))
                bottom[s] = -math.inf
            else:
                st0, st1 = -((p11 * g0 - a01 * g1) / det1), -((p00 * g1 - a10 * g0) / det1)
                bottom[s] = c0 + (g0 * -((q11 * g0 - a01 * g1) / det2) + g1 * -((q00 * g1 - a10 * g0) / det2))
            u0, u1, sh = ui[0], ui[1], shrink[s]
            trial = [min(max(u0 + sh * st0, lo[0]), hi[0]), min(max(u1 + sh * st1, lo[1]), hi[1])]
            st0, st1 = trial[0] - u0, trial[1] - u1
            moved = max(abs(st0) / (abs(u0) + tol), abs(st1) / (abs(u1) + tol))
            quad = st0 * a00 * st0 + st0 * a01 * st1 + st1 * a10 * st0 + st1 * a11 * st1
            pred = -(2.0 * (g0 * st0 + g1 * st1) + quad)
            if moved <= tol or gnorm <= tol or c0 == 0.0 or (0 <= pred <= 1e-2 * tol * c0):
                converged[s], active[s] = True, False
                continue
            trial_rows.append(s)
            trials.append(trial)
            info.append((pred, g0 * st0 + g1 * st1))
        if trial_rows:
            rt, jt, ct, ht, ft, dft, gt, nt = _stencil_2(prob, trials, fc, precise)
            exact_now = precise and fix is None
            for k, s in enumerate(trial_rows):
                pred, g_step = info[k]
                c0, cn = C[s], ct[k]
                actual = c0 - cn
                better = cn < c0
                rho = actual / pred if pred > 0 else 0.0
                done = better and actual <= tol * c0 and pred <= tol * c0
                if better:
                    U[s], C[s], H[s], G[s], NN[s] = trials[k], cn, ht[k], gt[k], nt[k]
                    R[s], J[s], F0[s], DF[s], EX[s] = rt[k], jt[k], ft[k], dft[k], exact_now
                    lam[s] *= max(0.1, 1.0 - (2.0 * rho - 1.0) ** 3)
                    nu[s] = 2.0
                    shrink[s] = min(1.0, 2.0 * shrink[s])
                else:
                    lam[s] *= nu[s]
                    nu[s] *= 2.0
                    gd = 2.0 * g_step
                    curv = (cn - c0) - gd
                    tstar = -gd / (2.0 * curv) if curv > 0 else 0.5
                    shrink[s] = min(max(tstar, 0.1), 0.5)
                if done or nu[s] > 2.0**40:
                    converged[s], active[s] = True, False
        if budget and any(converged):  # once one start has converged, the others get a budget
            first_done = it if first_done is None else first_done
            if it - first_done >= EXTRA_ITERATIONS:
                best = min(C[s] for s in range(m) if converged[s])
                for s in range(m):
                    active[s] = active[s] and bottom[s] < best * (1.0 - 1e-6)
    cost = np.array(C)
    state_out = (np.array(R), np.array(J), cost, np.array(H), np.array(F0), np.array(DF), np.array(EX))
    return np.array(U), cost, np.array(converged), it, state_out


_KEEP_BOTH = (True, True)


def _pd_closed(h: list[list[float]]) -> bool:
    """`_curvature`'s 2 x 2 test: finite, positive definite (det > 1e-10 of the top eigenvalue^2)."""
    a, b, c = h[0][0], h[0][1], h[1][1]
    if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c) and math.isfinite(h[1][0])):
        return False
    half = 0.5 * (a + c)
    top = half + math.sqrt(max(half * half - (a * c - b * b), 0.0))
    return top > 0 and (a * c - b * b) > 1e-10 * top * top


def _pd_kept(h: list[list[float]], keep: list[bool]) -> bool:
    """`_curvature`'s test on the kept block: the held rows filled with the largest |diagonal| of
    the block, then smallest eigenvalue > 1e-10 of the largest."""
    hk = [[h[i][j] if keep[i] and keep[j] else 0.0 for j in range(2)] for i in range(2)]
    if not all(math.isfinite(x) for row in hk for x in row):
        return False
    fill = max(abs(hk[0][0]), abs(hk[1][1]))
    a = hk[0][0] + (0.0 if keep[0] else fill)
    c = hk[1][1] + (0.0 if keep[1] else fill)
    b = hk[0][1]
    half, rad = 0.5 * (a + c), math.hypot(0.5 * (a - c), b)
    ev0, ev1 = half - rad, half + rad
    return ev0 > 1e-10 * max(abs(ev1), 1e-300)


def _damped_step(
    A: np.ndarray, g: np.ndarray, dscale: np.ndarray, lam: np.ndarray, held: np.ndarray | float,
    eye: np.ndarray, c0: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(the damped step -(A + lam D + held)^-1 g, the local quadratic model's minimum
    c0 - g^T (A + 1e-12 D + held)^-1 g, the multistart budget) per start, both systems in one solve;
    a singular damped system gives a damped gradient step and no bound on the minimum."""
    try:
        rhs = np.stack([g, g], axis=2)
        both = np.stack([A + (lam[:, None] * dscale)[:, :, None] * eye + held,
                         A + (1e-12 * dscale)[:, :, None] * eye + held])
        sol = np.linalg.solve(both, rhs[None])
        step, full = -sol[0, :, :, 0], -sol[1, :, :, 1]
        return step, c0 + np.sum(g * full, axis=1)
    except np.linalg.LinAlgError:
        return -g / (dscale * (1.0 + lam[:, None])), np.full(c0.shape, -np.inf)


@functools.lru_cache(maxsize=16)
def _local_pattern(q: int, precise: bool) -> tuple[np.ndarray, np.ndarray, tuple[tuple[int, int], ...]]:
    """(up, down, pairs) of `Problem.local`'s stencil for q free coordinates: per point, which of
    the steps (precise: the q J steps, then the q H steps; else the q H steps) go up and which go
    down: the centre, (precise: each J step up, each down,) each H step up, each down, then for
    every pair (j, k) both H steps up and both down."""
    pairs = tuple((j, k) for j in range(q) for k in range(j + 1, q))
    hc, ho = (q, 1 + 2 * q) if precise else (0, 1)
    up = np.zeros((ho + 2 * q + 2 * len(pairs), hc + q))
    dn = np.zeros_like(up)
    for j in range(q):
        if precise:
            up[1 + j, j] = 1.0
            dn[1 + q + j, j] = 1.0
        up[ho + j, hc + j] = 1.0
        dn[ho + q + j, hc + j] = 1.0
    for t, (j, k) in enumerate(pairs):
        up[ho + 2 * q + 2 * t, [hc + j, hc + k]] = 1.0
        dn[ho + 2 * q + 2 * t + 1, [hc + j, hc + k]] = 1.0
    return up, dn, pairs


def _curvature(gauss_newton: np.ndarray, hessian: np.ndarray, keep: np.ndarray | None) -> np.ndarray:
    """Per start, the Hessian of cost / 2 where it is finite and positive definite on the `keep`
    coordinates (None: all; Newton steps, quadratic convergence also for non-zero residuals), else
    J^T J (Gauss-Newton, always >= 0). The held coordinates' rows do not take part in the test;
    positive definite: smallest eigenvalue > 1e-10 of the largest."""
    p = hessian.shape[1]
    if keep is None:
        hk = hessian
    else:
        hk = np.where(keep[:, :, None] & keep[:, None, :], hessian, 0.0)
    ok = np.all(np.isfinite(hk), axis=(1, 2))
    hk = np.where(ok[:, None, None], hk, 0.0)
    if p == 1:
        pd = ok & (hk[:, 0, 0] > 0)
    elif p == 2 and keep is None:  # the 2 x 2 eigenvalues in closed form
        a, b, c = hk[:, 0, 0], hk[:, 0, 1], hk[:, 1, 1]
        half = 0.5 * (a + c)
        top = half + np.sqrt(np.maximum(half * half - (a * c - b * b), 0.0))
        pd = ok & (top > 0) & ((a * c - b * b) > 1e-10 * top * top)
    else:
        if keep is not None:
            diag = np.diagonal(hk, axis1=1, axis2=2)
            fill = np.max(np.abs(diag), axis=1)  # within the kept block's eigenvalue range
            hk = hk + (np.where(keep, 0.0, 1.0) * fill[:, None])[:, :, None] * np.eye(p)
        ev = np.linalg.eigvalsh(hk)
        pd = ok & (ev[:, 0] > 1e-10 * np.maximum(np.abs(ev[:, -1]), 1e-300))
    return np.where(pd[:, None, None], hessian, gauss_newton)


def _inside(u: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """u clipped into [lb, ub]."""
    return np.minimum(np.maximum(u, lb), ub)


def full_jacobian(
    prob: Problem, u: np.ndarray, f: np.ndarray | None = None, df: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """(J (n, 1 + p), f (n,), s) of the unprojected weighted residuals w (y - s f(u)) in (s, u);
    f (n,) and df/du (n, p) at u from the precise stencil when given (the optimiser's last step)."""
    if f is None or df is None:
        with np.errstate(all="ignore"):
            fs, dfs = prob.stencil(np.asarray(u, dtype=float)[None, :])
        f, df = fs[:, 0], dfs[:, 0, :]
    s = float(prob.scales(f[:, None])[0])
    return np.column_stack([-prob.w * f, -prob.w[:, None] * s * df]), f, s


def covariance(jac: np.ndarray, s2: float) -> tuple[np.ndarray, float]:
    """s2 (J^T J)^+ by SVD (module docstring) and the condition number of J."""
    _, sv, vt = np.linalg.svd(jac, full_matrices=False)
    k = jac.shape[1]
    svl = sv.tolist()  # the few singular values as Python floats
    if not svl or not svl[0] > 0:
        return np.full((k, k), np.inf), math.inf
    keep = [x > 1e-12 * svl[0] for x in svl]
    # 1 / sv^2 of the kept values (inf where sv^2 underflows), as numpy has it
    inv = np.array([(1.0 / (x * x) if x * x > 0 else math.inf) if kept else 0.0
                    for x, kept in zip(svl, keep, strict=True)])
    cov = (vt.T * inv) @ vt * s2
    # a subnormal smallest singular value: the condition number is inf
    cond = svl[0] / svl[-1] if svl[-1] > 0 else math.inf  # overflows to inf
    if not all(keep):
        null = vt[~np.array(keep)]
        cov = cov + (null.T @ null) * 1e300
    return cov, cond


def combination_variance(jac: np.ndarray, grad: np.ndarray, s2: float, rcond: float = 1e-8) -> float:
    """s2 g^T (J^T J)^+ g of an identifiable combination with gradient g; directions with singular
    values below rcond of the largest carry no information and are dropped (an identifiable
    combination is orthogonal to them)."""
    _, sv, vt = np.linalg.svd(jac, full_matrices=False)
    if sv.size == 0 or not sv[0] > 0:
        return math.inf
    keep = sv > rcond * sv[0]
    proj = vt[keep] @ grad
    return float(np.sum((proj / sv[keep]) ** 2)) * s2

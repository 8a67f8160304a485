"""The least-squares problem of one fit: the scale profiled out, one Jacobian, the covariance.

Model:  y_i = s f(x_i; p) + e_i,  e_i ~ N(0, sd_i^2),  w_i = 1 / sd_i.

Variable projection: for given shape parameters p the best scale is linear,
    s*(p) = sum(w^2 f y) / sum(w^2 f^2),
so the optimiser only sees r(p) = w (y - s*(p) f(p)). Its Jacobian follows from f and df/dp alone:
    dr/dp = -w (s* df/dp + f ds*/dp),  ds*/dp = (sum(w^2 y df) - 2 s* sum(w^2 f df)) / sum(w^2 f^2).

One Jacobian: df/dp comes from central differences (step 1e-6 max(1, |u|) in the internal
coordinates, shortened at a bound), computed for every parameter vector of a batch in one call of
the prepared model (`analysis.models.prepare`), with the parameter vectors as a trailing axis. The
same routine serves the optimiser and the covariance.

Optimiser (`solve`): Levenberg-Marquardt with Marquardt's diagonal scaling, run on all starts of the
multistart at once (one model call per iteration for the whole batch), box bounds by projection
with an active set (a coordinate at its bound whose descent direction points outwards is frozen
for that step). A start stops when a step changes the cost by less than `tol` relative, moves the
coordinates by less than `tol` relative, or the gradient's scaled norm falls below `tol`.

Covariance (`covariance`): C = b (J^T J)^+ in (s, u) from the Jacobian of the unprojected weighted
residuals at the optimum, by SVD (singular values below 1e-12 of the largest dropped: infinite
variance along them), with b = 1 (stderr taken as true) or b = max(1, chi^2 / dof) (Birge ratio).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from analysis.fitting.parameters import ParameterSet
from analysis.models import PreparedModel

H_REL = 1e-6
BAD_COST = 1e300


class Problem:
    """Weighted residuals of one model at one geometry with the scale profiled out."""

    def __init__(self, model: PreparedModel, y: np.ndarray, sd: np.ndarray, params: ParameterSet) -> None:
        """model: prepared at the measurement geometry with shape (n, 1); y, sd: (n,)."""
        self.model, self.params = model, params
        self.y, self.w = y, 1.0 / sd
        self.w2 = self.w * self.w
        self.w2y = self.w2 * y
        self.evaluations = 0
        self.calls = 0
        self.lower, self.upper = params.bounds()
        held = params.held
        self._held = {k: v for k, v in held.items()}

    # -------------------------------------------------------------- model values
    def shapes(self, us: np.ndarray) -> np.ndarray:
        """f(x; p) for the rows of `us` (internal coordinates): (n, m); non-finite values kept."""
        us = np.atleast_2d(us)
        self.evaluations += us.shape[0]
        self.calls += 1
        kwargs = self.params.model_kwargs(us)
        with np.errstate(all="ignore"):
            f = self.model(**self._held, **kwargs)
        return np.broadcast_to(f, (self.y.size, us.shape[0]))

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

    # -------------------------------------------------------------- projection
    def scales(self, f: np.ndarray) -> np.ndarray:
        """Profiled scale per column of f (n, m)."""
        den = self.w2 @ (f * f)
        num = self.w2y @ f
        return np.divide(num, den, out=np.zeros_like(num), where=den > 0)

    def costs(self, f: np.ndarray) -> np.ndarray:
        """chi^2 with the scale profiled out, per column; BAD_COST for non-finite models."""
        with np.errstate(all="ignore"):
            fz = np.where(np.isfinite(f), f, 0.0)
            r = self.w[:, None] * (self.y[:, None] - self.scales(fz) * fz)
            c = np.sum(r * r, axis=0)
        return np.where(np.all(np.isfinite(f), axis=0) & np.isfinite(c), c, BAD_COST)

    def residual_jacobian(self, f: np.ndarray, df: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r (m, n), J (m, n, p), cost (m,)) of the projected residuals (module docstring)."""
        with np.errstate(all="ignore"):
            ok = np.all(np.isfinite(f), axis=0) & np.all(np.isfinite(df), axis=(0, 2))
            f = np.where(ok[None, :], f, 0.0)
            df = np.where(ok[None, :, None], df, 0.0)
            den = self.w2 @ (f * f)
            den_safe = np.where(den > 0, den, 1.0)
            s = np.where(den > 0, (self.w2y @ f) / den_safe, 0.0)
            ds = np.einsum("n,nmp->mp", self.w2y, df) - 2.0 * s[:, None] * np.einsum(
                "n,nm,nmp->mp", self.w2, f, df
            )
            ds = ds / den_safe[:, None]
            r = (self.w[:, None] * (self.y[:, None] - s[None, :] * f)).T
            jac = -self.w[:, None, None] * (s[None, :, None] * df + f[:, :, None] * ds[None, :, :])
            jac = np.transpose(jac, (1, 0, 2))
            cost = np.sum(r * r, axis=1)
        cost = np.where(ok & np.isfinite(cost), cost, BAD_COST)
        return r, jac, cost


@dataclass
class Solution:
    """The best start's optimum: internal coordinates, chi^2, convergence and a message."""

    u: np.ndarray
    cost: float
    converged: bool
    message: str
    iterations: int


def solve(prob: Problem, starts: np.ndarray, tol: float, max_iterations: int) -> Solution:
    """Levenberg-Marquardt on every row of `starts` at once (module docstring); the best result."""
    lo, hi = prob.lower, prob.upper
    u = _inside(np.atleast_2d(np.asarray(starts, dtype=float)), lo, hi)
    m, p = u.shape
    f, df = prob.stencil(u)
    r, jac, cost = prob.residual_jacobian(f, df)
    lam = np.full(m, 1e-3)
    active = cost < BAD_COST
    converged = np.zeros(m, dtype=bool)
    it = 0
    eye = np.eye(p)
    while active.any() and it < max_iterations:
        it += 1
        idx = np.flatnonzero(active)
        J, rr = jac[idx], r[idx]
        g = np.einsum("mnp,mn->mp", J, rr)  # gradient of cost/2
        A = np.einsum("mnp,mnq->mpq", J, J)
        ui = u[idx]
        frozen = ((ui <= lo) & (g > 0)) | ((ui >= hi) & (g < 0))
        g = np.where(frozen, 0.0, g)
        keep = (~frozen)[:, :, None] & (~frozen)[:, None, :]
        A = np.where(keep, A, 0.0)
        d = np.diagonal(A, axis1=1, axis2=2)
        dscale = np.maximum(d, 1e-12 * np.maximum(d.max(axis=1, keepdims=True), 1e-300))
        gnorm = np.max(np.abs(g) / np.sqrt(dscale), axis=1) / np.maximum(np.sqrt(cost[idx]), 1e-300)
        M = A + (lam[idx, None, None] * dscale[:, :, None]) * eye + np.where(keep, 0.0, eye)
        try:
            step = -np.linalg.solve(M, g[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:
            step = -g / dscale
        trial = np.clip(ui + step, lo, hi)
        ft, dft = prob.stencil(trial)
        rt, jt, ct = prob.residual_jacobian(ft, dft)
        old = cost[idx]
        better = ct < old
        moved = np.max(np.abs(trial - ui) / (np.abs(ui) + tol), axis=1)
        small_step = moved <= tol
        small_change = better & ((old - ct) <= tol * old)
        done = small_step | small_change | (gnorm <= tol) | (old == 0.0)
        # accept the better trials
        acc = idx[better]
        u[acc], r[acc], jac[acc], cost[acc] = trial[better], rt[better], jt[better], ct[better]
        lam[acc] = np.maximum(lam[acc] / 5.0, 1e-12)
        rej = idx[~better]
        lam[rej] = lam[rej] * 8.0
        done |= lam[idx] > 1e16
        converged[idx[done]] = True
        active[idx[done]] = False
    best = int(np.argmin(cost))
    ok = bool(converged[best]) and cost[best] < BAD_COST
    msg = (
        "converged"
        if ok
        else (
            f"iteration limit ({max_iterations}) reached"
            if cost[best] < BAD_COST
            else "the model is not finite at any start"
        )
    )
    return Solution(u[best].copy(), float(cost[best]), ok, msg, it)


def _inside(u: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """u clipped into [lb, ub]."""
    return np.minimum(np.maximum(u, lb), ub)


def full_jacobian(prob: Problem, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(J (n, 1 + p), f (n,), s) of the unprojected weighted residuals w (y - s f(u)) in (s, u)."""
    f, df = prob.stencil(np.asarray(u, dtype=float)[None, :])
    s = float(prob.scales(f)[0])
    f0 = f[:, 0]
    cols = [-prob.w * f0] + [-prob.w * s * df[:, 0, j] for j in range(df.shape[2])]
    return np.column_stack(cols), f0, s


def covariance(jac: np.ndarray, s2: float) -> tuple[np.ndarray, float]:
    """s2 (J^T J)^+ by SVD (module docstring) and the condition number of J."""
    _, sv, vt = np.linalg.svd(jac, full_matrices=False)
    k = jac.shape[1]
    if sv.size == 0 or not sv[0] > 0:
        return np.full((k, k), np.inf), math.inf
    keep = sv > 1e-12 * sv[0]
    inv = np.where(keep, 1.0 / np.where(keep, sv, 1.0) ** 2, 0.0)
    cov = (vt.T * inv) @ vt * s2
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if not keep.all():
        null = vt[~keep]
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

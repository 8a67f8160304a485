"""An error model that admits misfit: fits that stay fair when no model describes the data.

Error model (per measurement i, in the units of the data):

    sd_i^2 = se_i^2 + (rel * yhat_i)^2 + abs^2

se_i: the given standard errors (0 when the table has none); yhat_i: the fitted model; rel: a
relative misfit (the model's shape is wrong by about rel of the signal, e.g. texture, shadowing,
interreflections, calibration); abs: an absolute floor (background, read noise, quantisation).

Estimation, iteratively reweighted generalised least squares with the variance parameters by
maximum likelihood (pseudo-likelihood; Carroll & Ruppert, "Transformation and Weighting in
Regression", 1988, ch. 2-3):

  0. sd = se (given), or sd = 1 (none: ordinary least squares);
  1. fit the model with these sd (analysis.fitting.fit_model) -> yhat, r = y - yhat;
  2. (rel, abs) = argmin over rel, abs >= 0 of
         NLL = 1/2 sum_i [ log(v_i) + r_i^2 / v_i ],   v_i = se_i^2 + rel^2 yhat_i^2 + abs^2
     with yhat held fixed (projected Newton on rel^2, abs^2 >= 0, analytic gradient and Hessian);
  3. sd from (rel, abs); back to 1 until -2 log L (below) changes by less than M2LL_TOL between
     two reweighted fits (0.1: immaterial for an AIC comparison), at most MAX_ITER (25) reweighted
     fits; the visited fit of highest likelihood is kept. Each refit is warm-started at the previous
     fit's parameters (fit_model `start`: no start grid, so the iteration cannot jump between basins
     of the weighted chi^2), and from the second reweighting on, the fitted values in the variance
     function, f_k, move half-way: f_k = (f_{k-1} + yhat_k) / 2 (damping: undamped, the reweighting
     oscillates, a higher peak giving it larger sd and so a lower peak next; the fixed point is the
     same). On CUReT (61 samples x 6 models) the earlier scheme (grid restarts, rel and abs damped,
     8 refits) left 32 of 366 fits unconverged; this one converges on all 366 (bench/results/curet.md,
     2026-12-17 02:35 UTC); on samples 6, 20, 41 its AICs equal or beat the earlier ones.

Why it makes a wrong model's fit fair: with se alone, measurements at grazing angles (tiny values,
tiny se) carry almost all the weight, and a model of the wrong shape is pulled to a flat line
near zero. The misfit term (rel * yhat)^2 gives every measurement a standard deviation of at
least its share of the misfit, so no handful of points can dominate. When the model does describe
the data within se, the maximum likelihood puts rel and abs at (or near) zero and the fit is the
ordinary weighted one.

Intervals: the last fit's covariance is computed with these sd, so its standard errors and 95 %
intervals include the misfit (the fitter's Birge-ratio inflation, chi^2 / dof ~ n / (n - k) at the
likelihood optimum, supplies the degrees-of-freedom correction). Not included: the uncertainty of
rel and abs themselves (a second-order effect for n >> 3).

Model comparison: every model gets its own error model, so chi^2 is ~ n for all and a chi^2-based
AIC says nothing. `aic`/`bic` here use the full Gaussian likelihood,

    -2 log L = sum_i [ log(2 pi sd_i^2) + r_i^2 / sd_i^2 ],
    AIC = -2 log L + 2 k,  BIC = -2 log L + k ln n,

with k = the fitted parameters (scale included) + the estimated error parameters (2, or 0 when
the error model is not estimated); these are comparable across models fitted to the same data.

`relative_rms` = sqrt(mean(((y_i - yhat_i) / y_i)^2)): the misfit as a fraction of the measured
value (y > 0: table readers exclude non-positive values).

The "auto" rule (sessions' default, `fit_with_auto_error_model`): every model is first fitted with
the measured standard errors alone. If its chi^2 passes the goodness-of-fit test,

    p = P(chi^2_dof >= chi^2) >= GOF_LEVEL = 1e-3   (upper tail; dof = n - fitted parameters),

the measured errors are kept (sd = se, no error parameters: k = the fitted parameters); where it
is rejected, the model is refitted with the misfit error model above (k + 2). GOF_LEVEL is the
fitter's own "poor fit" level (analysis.fitting.fit.POOR_FIT_P), fixed before this rule existed and
before any session judged it. A model that describes the data keeps its calibrated errors and
statistics (it is rejected with probability 1e-3); a model of the wrong shape gets a fair fit.
All models are then ranked by AIC/BIC of the full Gaussian likelihood above, each with its own sd:
comparable, because every likelihood is of the same data. `ErrorModel.selection` records the test
(chi^2, dof, p, level) and the reason for the choice.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import special

from analysis.fitting.fit import POOR_FIT_P

MAX_ITER = 25
REFIT_OPTIONS = {"multistart": 1}  # refits without a warm start: the best grid start under the new weights
M2LL_TOL = 0.1  # -2 log L changing by less than this between two reweighted fits: converged
DAMP_AFTER = 1  # from the second reweighting on, the variance function's fitted values move half-way
FLOOR = 1e-9  # sd never below FLOOR * max |y| (keeps the likelihood finite on exact data)
FORM = "sd_i^2 = se_i^2 + (rel * yhat_i)^2 + abs^2"
GOF_LEVEL = POOR_FIT_P  # the "auto" rule's goodness-of-fit level (module docstring): the fitter's own


@dataclass(frozen=True)
class ErrorModel:
    """The error model of one fit (module docstring). abs is in the units of the data."""

    rel: float
    abs: float
    stderr_given: bool
    estimated: bool
    iterations: int
    converged: bool
    selection: Mapping[str, Any] | None = None  # the "auto" rule's test and reason (module docstring)

    def sd(self, se: np.ndarray | None, yhat: np.ndarray, scale: float) -> np.ndarray:
        """sd_i = sqrt(se_i^2 + (rel yhat_i)^2 + abs^2), never below FLOOR * scale."""
        se2 = 0.0 if se is None else np.asarray(se, dtype=float) ** 2
        v = se2 + (self.rel * np.asarray(yhat, dtype=float)) ** 2 + self.abs**2
        return np.sqrt(np.maximum(v, (FLOOR * scale) ** 2))

    def describe(self) -> str:
        """One line for the report."""
        why = f"; {self.selection['reason']}" if self.selection else ""
        if not self.estimated:
            return f"sd_i = se_i (given standard errors, no misfit term){why}"
        se = "se_i (given) " if self.stderr_given else "no se_i, "
        return (
            f"{FORM}: {se}rel = {self.rel:.4g} ({100 * self.rel:.3g} % of the model), abs = {self.abs:.4g} "
            f"(maximum likelihood, {self.iterations} reweighted fits"
            f"{'' if self.converged else ', NOT converged'}){why}"
        )

    def to_dict(self) -> dict[str, Any]:
        """The `error_model` object of report.json."""
        return {
            "form": FORM if self.estimated else "sd_i = se_i",
            "rel": _num(self.rel),
            "abs": _num(self.abs),
            "stderr_given": self.stderr_given,
            "estimated": self.estimated,
            "method": "maximum likelihood of rel, abs with the fit held; iteratively reweighted fits"
            if self.estimated
            else "given standard errors",
            "iterations": self.iterations,
            "converged": self.converged,
            "intervals_include_misfit": self.estimated,
            "description": self.describe(),
            **({} if self.selection is None else {"selection": dict(self.selection)}),
        }


def _num(x: float | None) -> float | None:
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


def estimate_error_model(
    residuals: np.ndarray, yhat: np.ndarray, se: np.ndarray | None, start: tuple[float, float] | None = None
) -> tuple[float, float]:
    """(rel, abs) >= 0 maximising the Gaussian likelihood of the residuals with
    v_i = se_i^2 + rel^2 yhat_i^2 + abs^2 (module docstring, step 2); abs in the data's units.
    Three starts (mixed, relative only, absolute only), or only `start` (the previous estimate of a
    reweighting) when given."""
    r = np.asarray(residuals, dtype=float)
    f = np.asarray(yhat, dtype=float)
    scale = float(max(np.max(np.abs(f)), np.max(np.abs(r)), 1e-300))
    rn, fn = r / scale, f / scale
    se2 = np.zeros_like(rn) if se is None else (np.asarray(se, dtype=float) / scale) ** 2
    floor2 = FLOOR**2
    f2 = fn * fn

    m2 = float(np.mean(rn * rn))
    p0 = [0.5 * m2 / max(float(np.mean(f2)), 1e-300), 0.5 * m2]
    starts = [p0, [p0[0] * 2.0, 0.0], [0.0, p0[1] * 2.0 + 1e-12]]
    if start is not None:  # a reweighting: the previous estimate, next to which the optimum lies
        starts = [[start[0] ** 2, (start[1] / scale) ** 2]]
    best = min((_projected_newton(rn * rn, f2, se2 + floor2, np.array(x0, dtype=float)) for x0 in starts),
               key=lambda t: t[1])
    p = np.maximum(best[0], 0.0)
    return math.sqrt(p[0]), math.sqrt(p[1]) * scale


def _nll(r2: np.ndarray, f2: np.ndarray, c: np.ndarray, p: np.ndarray) -> float:
    """1/2 sum [log v + r^2 / v], v = c + p0 f2 + p1 (step 2 of the module docstring)."""
    v = c + p[0] * f2 + p[1]
    return 0.5 * float(np.sum(np.log(v) + r2 / v))


def _projected_newton(
    r2: np.ndarray, f2: np.ndarray, c: np.ndarray, p: np.ndarray, max_iter: int = 200
) -> tuple[np.ndarray, float]:
    """min over p = (rel^2, abs^2) >= 0 of _nll: Newton steps with the analytic gradient and
    Hessian on the variables not held at their bound 0 (a variable at 0 whose gradient points out
    stays there), a Jacobi-scaled gradient step where the Hessian is not positive definite, and
    step halving until the likelihood improves. Stops when a step changes the NLL by less than
    1e-13 relative. Reaches the minimum of a 5-start L-BFGS-B (tests/tables/test_misfit.py); on the
    CUReT fits of samples 6, 20, 41 (6 models) the whole misfit fitting took 1.1 s CPU against 12.1 s
    with L-BFGS-B (which spent ~1 ms of bookkeeping a call on two variables) and grid restarts."""
    p = np.maximum(p, 0.0)
    cur = _nll(r2, f2, c, p)
    for _ in range(max_iter):
        v = c + p[0] * f2 + p[1]
        d = 0.5 * (1.0 / v - r2 / (v * v))
        h = 0.5 * (2.0 * r2 / (v * v * v) - 1.0 / (v * v))
        g = np.array([np.sum(d * f2), np.sum(d)])
        hess = np.array([[np.sum(h * f2 * f2), np.sum(h * f2)], [np.sum(h * f2), np.sum(h)]])
        free = ~((p <= 0.0) & (g > 0.0))
        if not free.any():
            break
        step = np.zeros(2)
        hf = hess[np.ix_(free, free)]
        gf = g[free]
        try:
            chol = np.linalg.cholesky(hf)
            step[free] = -np.linalg.solve(chol.T, np.linalg.solve(chol, gf))
        except np.linalg.LinAlgError:
            step[free] = -gf / np.maximum(np.abs(np.diag(hf)), 1e-300)
        t, improved = 1.0, False
        for _ in range(60):
            trial = np.maximum(p + t * step, 0.0)
            val = _nll(r2, f2, c, trial)
            if val < cur:
                improved = True
                break
            t *= 0.5
        if not improved:
            break
        done = cur - val <= 1e-13 * (1.0 + abs(cur))
        p, cur = trial, val
        if done:
            break
    return p, cur


@dataclass
class MisfitFit:
    """One model fitted with the misfit error model: the fitter's result (`fit`, its intervals
    computed with `sd`), the error model and the likelihood-based comparison numbers."""

    fit: Any
    error_model: ErrorModel
    sd: np.ndarray
    y: np.ndarray
    log_likelihood: float
    aic: float
    bic: float
    relative_rms: float
    seconds: float

    @property
    def ok(self) -> bool:
        """The fit succeeded."""
        return bool(self.fit.ok)

    @property
    def model(self) -> str:
        """The model's canonical name."""
        return str(self.fit.canonical)

    def to_dict(self) -> dict[str, Any]:
        """The fitter's `to_dict()` with `aic`/`bic` from the full likelihood (the fitter's
        chi^2-based ones kept as `aic_chi2`/`bic_chi2`), `log_likelihood`, `relative_rms`,
        `error_model` and each measurement's `sd`."""
        d = dict(self.fit.to_dict())
        d["aic_chi2"], d["bic_chi2"] = d.get("aic"), d.get("bic")
        d["aic"], d["bic"] = _num(self.aic), _num(self.bic)
        d["log_likelihood"] = _num(self.log_likelihood)
        d["relative_rms"] = _num(self.relative_rms)
        d["error_model"] = self.error_model.to_dict()
        d["sd"] = [_num(x) for x in self.sd]
        d["seconds"] = round(float(self.seconds), 6)
        return d


def _free_values(fit: Any) -> dict[str, float]:
    """Natural values of a fit's fitted (not derived) parameters: the warm start of the next refit."""
    return {k: float(p.value) for k, p in fit.params.items() if k != "scale" and not p.derived}


def _fit_once(
    model: str,
    y: np.ndarray,
    sd: np.ndarray,
    theta_i: np.ndarray,
    theta_r: np.ndarray | None,
    phi_r: np.ndarray | None,
    fixed: Mapping[str, float] | None,
    options: Mapping[str, Any],
) -> Any:
    from analysis.fitting import fit_model

    return fit_model(model, y, sd, theta_i, theta_r=theta_r, phi_r=phi_r, fixed=fixed, **options)


def fit_with_misfit(
    model: str,
    y: Sequence[float],
    stderr: Sequence[float] | None,
    theta_i: Sequence[float],
    theta_r: Sequence[float] | None = None,
    phi_r: Sequence[float] | None = None,
    fixed: Mapping[str, float] | None = None,
    estimate: bool = True,
    max_iter: int = MAX_ITER,
    refit: Mapping[str, Any] | None = None,
    first: Any = None,
    selection: Mapping[str, Any] | None = None,
    warm_start: bool = True,
    **options: Any,
) -> MisfitFit:
    """Fit `model` (analysis.fitting.fit_model; degrees, phi_r in B-K convention) with the error
    model of the module docstring. estimate=False uses the given stderr alone (then required).
    `options` go to fit_model unchanged; the reweighted refits use REFIT_OPTIONS (one start: the
    best grid point under the new weights) updated by `refit`. `first`: the fit with sd = stderr
    (or 1) already made, reused as step 1; `selection`: recorded in the error model. Never raises
    for a fit that fails numerically."""
    refit = dict(refit or {})
    t0 = time.perf_counter()
    yv = np.asarray(y, dtype=float)
    se = None if stderr is None else np.asarray(stderr, dtype=float)
    ti = np.asarray(theta_i, dtype=float)
    tr = None if theta_r is None else np.asarray(theta_r, dtype=float)
    pr = None if phi_r is None else np.asarray(phi_r, dtype=float)
    if se is None and not estimate:
        raise ValueError(f"fit {model}: no standard errors given and the error model is not estimated")
    scale = float(np.max(np.abs(yv))) if yv.size else 1.0
    sd = se.copy() if se is not None else np.ones_like(yv)
    rel = ab = 0.0
    iterations, converged = 1, not estimate
    fit = first if first is not None else _fit_once(model, yv, sd, ti, tr, pr, fixed, options)
    if estimate and fit.ok:
        visited = []  # (-2 log L, iteration, fit, sd, rel, abs) of every reweighted fit
        prev = None
        fvar = np.asarray(fit.predicted, dtype=float)  # the fitted values in the variance function
        for it in range(1, max_iter + 1):
            yhat = np.asarray(fit.predicted, dtype=float)
            # damped: the variance function follows the fitted values half-way, so that the
            # reweighting's 2-cycle (a higher peak -> larger sd there -> a lower peak) contracts
            fvar = 0.5 * (fvar + yhat) if it > DAMP_AFTER else yhat
            rel, ab = estimate_error_model(yv - yhat, fvar, se, (rel, ab) if it > 1 else None)
            sd = ErrorModel(rel, ab, se is not None, True, it, False).sd(se, fvar, scale)
            warm = {"start": _free_values(fit)} if warm_start else {}
            fit = _fit_once(model, yv, sd, ti, tr, pr, fixed, {**options, **REFIT_OPTIONS, **warm, **refit})
            if not fit.ok:
                break
            m2ll = _minus_2_log_l(yv, np.asarray(fit.predicted, dtype=float), sd)
            visited.append((m2ll, it, fit, sd, rel, ab))
            if prev is not None and abs(m2ll - prev) < M2LL_TOL:
                converged = True
                break
            prev = m2ll
        if visited:
            # the highest likelihood visited (a 2-cycle of reweighting cannot leave a worse fit)
            _, _, fit, sd, rel, ab = min(visited, key=lambda v: v[0])
            iterations = len(visited)
    em = ErrorModel(rel, ab, se is not None, estimate, iterations, converged, selection)
    return _finish(fit, em, sd, yv, t0)


def _finish(fit: Any, em: ErrorModel, sd: np.ndarray, yv: np.ndarray, t0: float) -> MisfitFit:
    """The likelihood, AIC/BIC (k = fitted parameters + 2 when the error model is estimated) and
    relative RMS of one fit under its error model (module docstring)."""
    if fit.ok:
        yhat = np.asarray(fit.predicted, dtype=float)
        r = yv - yhat
        n = yv.size
        k = len(getattr(fit, "correlation_names", ())) + (2 if em.estimated else 0)
        m2ll = _minus_2_log_l(yv, yhat, sd)
        ll, aic, bic = -0.5 * m2ll, m2ll + 2 * k, m2ll + k * math.log(max(n, 1))
        rel_rms = float(np.sqrt(np.mean((r / yv) ** 2))) if n else math.inf
    else:
        ll, aic, bic, rel_rms = -math.inf, math.inf, math.inf, math.inf
    return MisfitFit(fit, em, sd, yv, ll, aic, bic, rel_rms, time.perf_counter() - t0)


def goodness_of_fit(fit: Any) -> tuple[float, int, float]:
    """(chi^2, dof, p = P(chi^2_dof >= chi^2)) of a fit with its own sd; p = 1 without degrees of freedom."""
    chi2, dof = float(fit.chi2), int(fit.dof)
    p = float(special.chdtrc(dof, chi2)) if dof > 0 and math.isfinite(chi2) else 1.0
    return chi2, dof, p


def fit_with_auto_error_model(
    model: str,
    y: Sequence[float],
    stderr: Sequence[float],
    theta_i: Sequence[float],
    theta_r: Sequence[float] | None = None,
    phi_r: Sequence[float] | None = None,
    fixed: Mapping[str, float] | None = None,
    level: float = GOF_LEVEL,
    **options: Any,
) -> MisfitFit:
    """The "auto" rule (module docstring): the measured standard errors `stderr` where the model
    passes the chi^2 goodness-of-fit test at `level`, the misfit error model where it is rejected;
    the test and the reason are in `error_model.selection`. Degrees, phi_r in B-K convention."""
    t0 = time.perf_counter()
    yv = np.asarray(y, dtype=float)
    se = np.asarray(stderr, dtype=float)
    ti = np.asarray(theta_i, dtype=float)
    tr = None if theta_r is None else np.asarray(theta_r, dtype=float)
    pr = None if phi_r is None else np.asarray(phi_r, dtype=float)
    first = _fit_once(model, yv, se, ti, tr, pr, fixed, options)
    chi2, dof, p = goodness_of_fit(first) if first.ok else (math.inf, 0, 1.0)
    rejected = bool(first.ok and dof > 0 and p < level)
    test = f"chi^2 = {chi2:.4g} at {dof} dof with the measured errors, p = {p:.3g}"
    if not first.ok:
        reason = "the fit with the measured errors failed: nothing to test"
    elif dof <= 0:
        reason = "no degrees of freedom: the goodness-of-fit test cannot be made; measured errors kept"
    elif rejected:
        reason = f"{test} < {level:g}: rejected, so the misfit term is estimated"
    else:
        reason = f"{test} >= {level:g}: the model describes the data within their errors"
    selection = {
        "rule": "auto",
        "level": level,
        "chi2_measured": _num(chi2),
        "dof": dof,
        "p_value": _num(p),
        "rejected": rejected,
        "chosen": "misfit" if rejected else "measured",
        "reason": reason,
    }
    if rejected:
        mf = fit_with_misfit(
            model, yv, se, ti, tr, pr, fixed, True, first=first, selection=selection, **options
        )
        mf.seconds = time.perf_counter() - t0
        return mf
    em = ErrorModel(0.0, 0.0, True, False, 1, True, selection)
    return _finish(first, em, se, yv, t0)


def fit_models_with_auto_error_model(
    names: Sequence[str],
    y: Sequence[float],
    stderr: Sequence[float],
    theta_i: Sequence[float],
    theta_r: Sequence[float] | None = None,
    phi_r: Sequence[float] | None = None,
    fixed: Mapping[str, float] | None = None,
    **options: Any,
) -> dict[str, MisfitFit]:
    """fit_with_auto_error_model for every named model (names kept as keys)."""
    return {
        nm: fit_with_auto_error_model(nm, y, stderr, theta_i, theta_r, phi_r, fixed, **options)
        for nm in names
    }


def _minus_2_log_l(y: np.ndarray, yhat: np.ndarray, sd: np.ndarray) -> float:
    """-2 log L = sum log(2 pi sd^2) + ((y - yhat) / sd)^2 (module docstring)."""
    return float(np.sum(np.log(2.0 * math.pi * sd * sd) + ((y - yhat) / sd) ** 2))


def fit_models_with_misfit(
    names: Sequence[str],
    y: Sequence[float],
    stderr: Sequence[float] | None,
    theta_i: Sequence[float],
    theta_r: Sequence[float] | None = None,
    phi_r: Sequence[float] | None = None,
    fixed: Mapping[str, float] | None = None,
    estimate: bool = True,
    **options: Any,
) -> dict[str, MisfitFit]:
    """fit_with_misfit for every named model (names kept as keys)."""
    return {
        nm: fit_with_misfit(nm, y, stderr, theta_i, theta_r, phi_r, fixed, estimate, **options)
        for nm in names
    }


def rank(results: Mapping[str, MisfitFit], key: str = "aic") -> list[tuple[str, float, float]]:
    """[(name, criterion, delta)] best first by `aic` or `bic` (likelihood-based), fits that succeeded."""
    ok = [(n, float(getattr(r, key))) for n, r in results.items() if r.ok and math.isfinite(getattr(r, key))]
    ok.sort(key=lambda t: t[1])
    if not ok:
        return []
    best = ok[0][1]
    return [(n, a, a - best) for n, a in ok]

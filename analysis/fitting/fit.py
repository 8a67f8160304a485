"""Weighted least-squares fits of the registry's models to normalised radiance at any geometry.

Model:  y_i = s f(theta_i, theta_r, phi_r; p) + e_i,  e_i ~ N(0, sd_i^2),  with a free scale s
(A, I0, rho, albedo and the normalisation are all in s). Each fit (`fit_model`):

- holds `fixed` parameters (the wavelength: only k sigma and k T are identifiable) and fits the
  others inside the registry's bounds (parameters.py: log space, ridge parametrisation of sigma-T
  models with T = sigma / slope tied);
- profiles the scale out (variable projection, problem.py);
- starts from a grid: each parameter's default and the registry's `starts`, plus the model's
  `guess` from the data (the two-image slope estimate, co-located geometry only), costed in one
  model call (a B-K series summed to GRID_SERIES_TOL there: the grid only ranks starts); the
  best `multistart` local minima of chi^2 on the grid (distinct basins) and, with several free
  parameters, the brackets of the local minima of a coarse chi^2 profile along the
  parameter with the fewest start values are refined together by Levenberg-Marquardt
  (problem.solve; compiled, with the model, where the registry entry has a compiled form), each
  first moved to the vertex of the parabola through its grid neighbours;
  with one free parameter, by a Newton iteration kept between the start's grid neighbours
  (problem.newton_1d);
- covariance from the Jacobian of the weighted residuals in (s, p) at the optimum,
      C = b (J^T J)^+,  b = max(1, chi^2 / (n - k))  (covariance="scaled", the default)
  or b = 1 (covariance="unscaled": the stderr taken as true); 95 % intervals with the normal
  quantile when b = 1, Student's t at n - k degrees of freedom when the errors were inflated;
- reports RMSE, chi^2, reduced chi^2, AIC = chi^2 + 2k, BIC = chi^2 + k ln n (k counts the scale),
  convergence, evaluations, wall time and the model's error bound; a chi^2 less probable than
  POOR_FIT_P warns "poor fit"; fewer measurements than parameters is a failed fit;
- identifiability (identify.py): |corr| > correlation_limit is reported; for ridge models the
  registry's identifiable combinations (slope, T_eff) replace sigma and T when sigma is not
  determined;
- regime (regime.py, `fit_models`): each model's validity predicate from the registry, with
  g = (2 pi sigma / lambda)^2 (cos ti + cos tr)^2 at the measurements.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
from scipy import special

from analysis import models as _models
from analysis.fitting.identify import identifiable_combinations
from analysis.fitting.parameters import RIDGE_SLOPE_BOUNDS, Parameter, ParameterSet, Tie, make_parameter
from analysis.fitting.problem import BAD_COST, Problem, covariance, full_jacobian, solve
from analysis.fitting.regime import regime_warnings
from analysis.fitting.result import FitParam, FitResult
from analysis.models.geometry import cosd
from analysis.models.registry import SLOPE, roughness_g

INFORMATIVE_FRACTION = 0.05  # measurements whose value is >= 5 % of the peak carry the shape
POOR_FIT_P = 1e-3
GRID_SERIES_TOL = 1e-6  # the start grid only ranks starts: a B-K series summed to 1e-6 there (~0.26 ms less)
Z975 = float(special.ndtri(0.975))  # the normal 97.5 % quantile
GRID_LIMIT = 1200  # start-grid rows costed before the multistart (every combination up to 3 parameters)
Covariance = Literal["scaled", "unscaled"]


def model_spec(name: str) -> _models.ModelSpec:
    """The registry entry of `name` or its alias; ValueError (with "did you mean") if unknown."""
    return _models.resolve(name)


def canonical_name(name: str) -> str:
    """The registry's own name of `name` (aliases resolved)."""
    return model_spec(name).name


def _parameters(spec: _models.ModelSpec, fixed: Mapping[str, float]) -> ParameterSet:
    free: list[Parameter] = []
    held: dict[str, float] = {}
    for p in spec.params:
        if p.name in fixed:
            held[p.name] = float(fixed[p.name])
        else:
            free.append(make_parameter(p.name, p.lower, p.upper, p.default, p.unit, p.positive))
    ties: list[Tie] = []
    ridge = spec.knowledge.ridge
    names = [p.name for p in free]
    if ridge is not None and ridge[0] in names and ridge[1] in names:
        sig_name, t_name, slope_name = ridge
        i = names.index(t_name)
        t_p, s_p = free[i], free[names.index(sig_name)]
        start = min(max(s_p.value / max(t_p.value, 1e-300), 1e-3), 1e3)
        free[i] = Parameter(slope_name, start, RIDGE_SLOPE_BOUNDS[0], RIDGE_SLOPE_BOUNDS[1], True, True, "")
        ties.append(Tie(t_name, sig_name, slope_name, t_p.lower, t_p.upper, t_p.unit))
    return ParameterSet(free, held, ties)


def _candidates(p: Parameter, spec: _models.ModelSpec, guessed: Mapping[str, Sequence[float]]) -> list[float]:
    """Start values of one free parameter inside its bounds: default, registry starts, guesses."""
    cands: list[float] = [p.value, *guessed.get(p.name, ())]
    own = next((q for q in spec.params if q.name == p.name), None)
    if own is not None and own.starts:
        cands += list(own.starts)
    elif p.name == (spec.knowledge.ridge or ("", "", ""))[2]:
        cands += list(SLOPE.starts)
    elif math.isfinite(p.lower) and math.isfinite(p.upper):
        grid = np.geomspace(p.lower, p.upper, 6) if p.log else np.linspace(p.lower, p.upper, 6)
        cands += list(grid[1:-1])
    out: list[float] = []
    for c in cands:
        c = float(min(max(float(c), p.lower), p.upper))
        if (p.log and c <= 0) or c in out:
            continue
        out.append(c)
    return out


def _grid(
    ps: ParameterSet, spec: _models.ModelSpec, guessed: Mapping[str, Sequence[float]]
) -> tuple[np.ndarray, tuple[int, ...] | None]:
    """(internal coordinates of the start grid (rows), the mesh shape): every combination of the
    free parameters' sorted start values, or at most GRID_LIMIT rows evenly thinned (shape None)."""
    axes = [np.unique(np.asarray(p.to_internal(np.array(_candidates(p, spec, guessed))), dtype=float))
            for p in ps.free]
    shape: tuple[int, ...] | None = tuple(a.size for a in axes)
    if axes:  # the rows of the "ij" mesh (row-major over the axes), each axis broadcast into its column
        d = len(axes)
        grid = np.empty((math.prod(shape), d))
        cells = grid.reshape(*shape, d)  # type: ignore[misc]
        for j, a in enumerate(axes):
            cells[..., j] = a.reshape([-1 if k == j else 1 for k in range(d)])
    else:
        grid = np.zeros((1, 0))
    if len(grid) > GRID_LIMIT:
        idx = np.unique(np.linspace(0, len(grid) - 1, GRID_LIMIT).round().astype(int))
        grid, shape = grid[idx], None
    return grid, shape


def _grid_minima(cost: np.ndarray, shape: tuple[int, ...] | None) -> np.ndarray:
    """Indices of the grid rows that are local minima of chi^2 on the mesh (no neighbour along
    any axis is lower, some neighbour is higher: a plateau, where the model vanishes, is no
    basin), best first (the best row when there is none); every finite row, best first, when the
    mesh was thinned."""
    order = np.argsort(cost, kind="stable")
    order = order[cost[order] < BAD_COST]
    if shape is None or not shape:
        return order
    c = cost.reshape(shape)
    if len(shape) == 1:  # one free parameter: the neighbours along the line
        ahead = np.append(c[1:], np.inf)
        behind = np.insert(c[:-1], 0, np.inf)
        low = (c <= ahead) & (c <= behind)
        low &= ((c < ahead) & (ahead < BAD_COST)) | ((c < behind) & (behind < BAD_COST))
        minima = order[low[order]]
        return minima if minima.size else order[:1]
    low = np.ones(shape, dtype=bool)
    strict = np.zeros(shape, dtype=bool)  # lower than some neighbour: not inside a plateau
    finite = c < BAD_COST
    for ax in range(len(shape)):  # each row against its neighbour ahead and behind along ax (none: inf)
        head = tuple(slice(None, -1) if a == ax else slice(None) for a in range(len(shape)))
        tail = tuple(slice(1, None) if a == ax else slice(None) for a in range(len(shape)))
        lo, hi = c[head], c[tail]  # pairs (row, the next row along ax)
        low[head] &= lo <= hi
        low[tail] &= hi <= lo
        strict[head] |= (lo < hi) & finite[tail]
        strict[tail] |= (hi < lo) & finite[head]
    minima = order[(low & strict).ravel()[order]]
    return minima if minima.size else order[:1]


def _diverse_starts(
    grid: np.ndarray, shape: tuple[int, ...] | None, cost: np.ndarray, multistart: int
) -> tuple[np.ndarray, np.ndarray, int | None]:
    """(rows of `grid` to refine, rows to profile, the profiled coordinate): the `multistart` best
    local minima of chi^2 on the grid (distinct basins: two rows of one basin would end at the same
    optimum), plus, where several parameters are free, the best row for every start value of the
    parameter with the fewest values (n, say), which `solve` profiles: a weakly determined
    parameter can have several basins (chi^2(n) is multimodal when few angles are valid), and the
    best rows overall may all lie in one of them (tests/analysis/test_fit_basins.py)."""
    order = np.argsort(cost, kind="stable")
    order = order[cost[order] < BAD_COST]
    profiled: list[int] = []
    j: int | None = None
    if grid.shape[1] > 1 and order.size and shape is not None:  # a full mesh: its axes' sorted values
        j = int(np.argmin(shape))
        _, first = np.unique(np.unravel_index(order, shape)[j], return_index=True)
        profiled = order[first].tolist()  # the best row (order is sorted by cost) per value, ascending
    elif grid.shape[1] > 1 and order.size:
        counts = [np.unique(grid[:, j]).size for j in range(grid.shape[1])]
        j = int(np.argmin(counts))
        column = grid[order, j]
        for value in np.unique(column):
            profiled.append(int(order[np.flatnonzero(column == value)[0]]))  # order is sorted by cost
    # a row that is also profiled is refined there (at its own value of the profiled coordinate)
    picked = [int(i) for i in _grid_minima(cost, shape) if int(i) not in profiled][:multistart]
    if not picked and not profiled and order.size:
        picked = [int(order[0])]
    return np.asarray(picked, dtype=int), np.asarray(profiled, dtype=int), j


def _vertex_starts(
    grid: np.ndarray, shape: tuple[int, ...] | None, cost: np.ndarray, rows: np.ndarray, held: int | None
) -> np.ndarray:
    """The start coordinates of grid `rows`, each coordinate but `held` moved to the vertex of the
    parabola through chi^2 at the row and its two neighbours along that axis of the mesh (where
    both exist, are finite and curve upwards), kept between them: a start nearer its basin's
    minimum, in the same grid cell. The rows unchanged when the mesh was thinned."""
    starts = grid[rows].copy()
    if shape is None or not shape or rows.size == 0:
        return starts
    c = cost.reshape(shape)
    index = np.unravel_index(rows, shape)
    for ax in range(len(shape)):
        if ax == held or shape[ax] < 3:
            continue
        i = index[ax]
        inner = (i > 0) & (i < shape[ax] - 1)
        if not inner.any():
            continue
        im, ip = index[:ax] + (np.maximum(i - 1, 0),) + index[ax + 1 :], index[:ax] + (
            np.minimum(i + 1, shape[ax] - 1),) + index[ax + 1 :]
        c0, cm, cp = c[index], c[im], c[ip]
        x0 = starts[:, ax]
        xm, xp = grid[np.ravel_multi_index(im, shape), ax], grid[np.ravel_multi_index(ip, shape), ax]
        dm, dp = x0 - xm, xp - x0
        with np.errstate(all="ignore"):
            sm, sp = (c0 - cm) / dm, (cp - c0) / dp  # secant slopes
            curv = (sp - sm) / (0.5 * (dm + dp))
            vertex = x0 - 0.5 * (sm * dp + sp * dm) / (0.5 * (dm + dp)) / curv
        ok = inner & (curv > 0) & np.isfinite(vertex) & (np.maximum(cm, cp) < BAD_COST)
        starts[:, ax] = np.where(ok, np.clip(vertex, xm, xp), x0)
    return starts


def _cell_brackets(
    grid: np.ndarray, shape: tuple[int, ...] | None, rows: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> np.ndarray | None:
    """One free parameter: per grid row of `rows` (a local minimum of chi^2 on the line, or the best
    row) the interval between its grid neighbours (a bound where it has none), which holds a local
    minimum of chi^2: `newton_1d` keeps the start inside it. None for several parameters."""
    if shape is None or len(shape) != 1 or rows.size == 0:
        return None
    x = grid[:, 0]
    below = np.where(rows > 0, x[np.maximum(rows - 1, 0)], lower[0])
    above = np.where(rows < x.size - 1, x[np.minimum(rows + 1, x.size - 1)], upper[0])
    return np.column_stack([below, above])


def _geometry(theta_i: Any, theta_r: Any, phi_r: Any, n: int, name: str) -> tuple[np.ndarray, ...]:
    ti = np.asarray(theta_i, dtype=np.float64).ravel()
    tr = ti.copy() if theta_r is None else np.asarray(theta_r, dtype=np.float64).ravel()
    phi = (
        np.full(ti.shape, 180.0)
        if phi_r is None
        else np.broadcast_to(np.asarray(phi_r, dtype=np.float64), ti.shape).copy()
    )
    if not (ti.size == tr.size == phi.size == n):
        raise ValueError(f"fit {name}: theta_i, theta_r, phi_r, values and stderr differ in length")
    if not (np.all(np.isfinite(ti)) and np.all(np.isfinite(tr)) and np.all(np.isfinite(phi))):
        raise ValueError(f"fit {name}: non-finite input")
    for label, a in (("theta_i", ti), ("theta_r", tr)):
        if np.any((a < 0.0) | (a > 90.0)):
            raise ValueError(
                f"fit {name}: {label} must be in [0, 90] degrees (got {float(a[(a < 0) | (a > 90)][0])!r})"
            )
    return ti, tr, phi


def fit_model(
    model: str,
    y: Sequence[float] | np.ndarray,
    stderr: Sequence[float] | np.ndarray,
    theta_i: Sequence[float] | np.ndarray,
    theta_r: Sequence[float] | np.ndarray | None = None,
    phi_r: Sequence[float] | np.ndarray | float | None = None,
    fixed: Mapping[str, float] | None = None,
    *,
    tolerance: float = 1e-10,
    max_evaluations: int = 1000,
    multistart: int = 4,
    correlation_limit: float = 0.995,
    covariance_mode: Covariance = "scaled",
    start: Mapping[str, float] | None = None,
) -> FitResult:
    """Fit one model with a free scale (module docstring) to measurements y +/- stderr taken at
    (theta_i, theta_r, phi_r) in degrees, one triple per measurement (theta_r None: co-located,
    theta_r = theta_i; phi_r None: 180 deg, back-scatter). `fixed`: parameters held (names the
    model lacks are ignored). `start`: natural values of every free parameter (a previous fit's):
    refined from there alone, no start grid (a warm start, for reweighted refits). Raises
    ValueError for bad input; a fit that fails numerically returns ok=False / converged=False and
    says why in `warnings`."""
    t0 = time.perf_counter()
    yv = np.asarray(y, dtype=np.float64).ravel()
    sd = np.asarray(stderr, dtype=np.float64).ravel()
    if yv.shape != sd.shape:
        raise ValueError(f"fit {model}: values and stderr differ in length")
    if not (np.isfinite(yv).all() and np.isfinite(sd).all()):
        raise ValueError(f"fit {model}: non-finite input")
    if sd.size and float(sd.min()) <= 0:
        raise ValueError(f"fit {model}: standard errors must be positive")
    ti, tr, phi = _geometry(theta_i, theta_r, phi_r, yv.size, model)
    spec = model_spec(model)
    ps = _parameters(spec, dict(fixed or {}))
    n, k = int(yv.size), len(ps.free) + 1
    base = dict(model=model, spec=spec, ps=ps, n=n, t0=t0, geo=(ti, tr, phi))
    if n == 0:
        return _failed(why="no valid angles to fit", **base)
    if n < k:
        why = (
            f"too few angles: {n} valid angle(s) for {k} parameters (scale, "
            f"{', '.join(ps.names)}); no degrees of freedom, nothing fitted"
        )
        return _failed(why=why, **base)
    colocated = _models.is_colocated(ti, tr, phi)
    if colocated:  # the same values, without the second set of trigonometry
        prepared = _models.prepare(spec.name, ti[:, None])
    else:
        prepared = _models.prepare(spec.name, ti[:, None], tr[:, None], phi[:, None])
    prob = Problem(prepared, yv, sd, ps)
    warnings: list[str] = []
    converged, message = True, "linear: scale only"
    u = np.zeros(0)
    if ps.free:
        if start is not None and all(p.name in start for p in ps.free):  # a warm start alone
            at = [float(np.clip(start[p.name], p.lower, p.upper)) for p in ps.free]
            starts = np.array([[float(p.to_internal(np.array([v]))[0])
                                for p, v in zip(ps.free, at, strict=True)]])
            profile_starts, weakest, brackets = None, None, None
        else:
            guessed = spec.knowledge.guess(ti, tr, phi, yv) if spec.knowledge.guess is not None else {}
            grid, shape = _grid(ps, spec, guessed)
            with np.errstate(all="ignore"):
                cost = prob.grid_costs(grid, GRID_SERIES_TOL)
            picked, profiled, weakest = _diverse_starts(grid, shape, cost, multistart)
            if picked.size + profiled.size == 0:
                return _failed(why="model cannot be evaluated at any start", **base)
            starts = _vertex_starts(grid, shape, cost, picked, None)
            profile_starts = _vertex_starts(grid, shape, cost, profiled, weakest)
            brackets = _cell_brackets(grid, shape, picked, prob.lower, prob.upper)
        max_iterations = max(20, max_evaluations // (2 * len(ps.free) + 1))
        sol = solve(prob, starts, tolerance, max_iterations, weakest, profile_starts, brackets)
        if not sol.cost < BAD_COST:
            return _failed(why=sol.message, **base)
        u, converged, message = sol.u, sol.converged, sol.message
        jac, f, s = full_jacobian(prob, u, sol.f, sol.df)
    else:
        jac, f, s = full_jacobian(prob, u)
    if not np.all(np.isfinite(f)):
        return _failed(why="model is not finite at the fitted angles", **base)
    pred = s * f
    resid = yv - pred
    chi2 = float(np.sum((resid / sd) ** 2))
    dof = n - k
    birge2 = chi2 / dof if dof > 0 else 1.0
    inflate = covariance_mode == "scaled" and dof > 0 and birge2 > 1.0
    s2 = birge2 if inflate else 1.0
    cov, cond = covariance(jac, s2)
    sd_int = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = cov / np.outer(sd_int, sd_int)
    corr = np.minimum(np.maximum(np.where(np.isfinite(corr), corr, 0.0), -1.0), 1.0)
    corr.flat[:: corr.shape[0] + 1] = 1.0  # the diagonal
    tq = (
        (float(special.stdtrit(dof, 0.975)) if inflate else Z975)
        if dof > 0
        else math.inf
    )
    if dof <= 0:
        warnings.append(f"no degrees of freedom ({n} points, {k} parameters): no uncertainties")
    elif (p_fit := float(special.chdtrc(dof, chi2))) < POOR_FIT_P:
        warnings.append(
            f"poor fit: reduced chi^2 {chi2 / dof:.3g} at {dof} degrees of freedom (p = {p_fit:.2g}): "
            "the model does not describe the data within their errors"
            + ("; uncertainties inflated by the Birge ratio" if inflate else "")
        )
    params: dict[str, FitParam] = {
        "scale": _param("scale", s, sd_int[0], tq, False, "", -math.inf, math.inf, dof)
    }
    coords, natural = ps.coordinates_and_natural(u)
    for j, p in enumerate(ps.free):
        params[p.name] = _param(p.name, float(u[j]), sd_int[1 + j], tq, p.log, p.unit, p.lower, p.upper, dof)
        if params[p.name].at_bound:
            warnings.append(
                f"{p.name} = {coords[p.name]:.4g} {p.unit} sits at its bound "
                f"[{p.lower:g}, {p.upper:g}]: its interval is not meaningful"
            )
    non_ident = identifiable_combinations(
        spec,
        ps,
        params,
        natural,
        coords,
        jac,
        cov,
        sd_int,
        s2,
        tq,
        dof,
        cond,
        warnings,
        colocated,
    )
    corr_names = ["scale", *ps.names]
    for a in range(len(corr_names)):
        for b in range(a + 1, len(corr_names)):
            na, nb = corr_names[a], corr_names[b]
            if non_ident and spec.knowledge.ridge is not None and spec.knowledge.ridge[0] in (na, nb):
                continue
            if abs(corr[a, b]) > correlation_limit:
                warnings.append(
                    f"{na} and {nb} are strongly correlated (corr {corr[a, b]:+.4f}): "
                    "the data constrain mainly a combination of them"
                )
    informative = yv >= INFORMATIVE_FRACTION * float(np.max(yv))
    g_all, g_inf = _g_ranges(ti, tr, {**ps.held, **natural}, informative, colocated)
    if not converged:
        warnings.append(f"optimiser did not converge: {message}")
    if spec.knowledge.fit_warnings is not None:  # the model's own (registry), e.g. identifiability
        warnings.extend(spec.knowledge.fit_warnings(params))
    return FitResult(
        model=model,
        canonical=spec.name,
        params=params,
        fixed=dict(ps.held),
        non_identifiable=non_ident,
        correlation_names=corr_names,
        correlation=corr,
        rmse=math.sqrt(float(np.mean(resid**2))),
        chi2=chi2,
        chi2_reduced=chi2 / dof if dof > 0 else None,
        dof=dof,
        n_points=n,
        aic=chi2 + 2 * k,
        bic=chi2 + k * math.log(max(n, 1)),
        converged=converged,
        message=message,
        evaluations=prob.evaluations,
        seconds=time.perf_counter() - t0,
        error_bound=spec.error_bound,
        g_range=g_all,
        warnings=warnings,
        g_informative=g_inf,
        theta_i=ti,
        theta_r=tr,
        phi_r=phi,
        predicted=pred,
        residuals=resid,
        shape_values=natural,
        covariance_mode=covariance_mode,
        informative=informative,
    )


def _param(
    name: str, u: float, se_u: float, tq: float, log: bool, unit: str, lower: float, upper: float, dof: int
) -> FitParam:
    """A fitted coordinate u (internal) with its standard error as a FitParam in natural units."""
    value = math.exp(u) if log else float(u)
    at_bound = bool(math.isfinite(lower) and abs(value - lower) <= 1e-6 * max(1.0, abs(lower))) or bool(
        math.isfinite(upper) and abs(value - upper) <= 1e-6 * max(1.0, abs(upper))
    )
    if dof <= 0 or not math.isfinite(se_u) or se_u > 1e100:
        return FitParam(name, value, None, None, unit, log_space=log, at_bound=at_bound)
    half = tq * se_u
    if log:
        lo = math.exp(max(u - half, -700.0))
        hi = math.exp(u + half) if u + half < 700 else math.inf
        se = value * se_u
    else:
        lo, hi, se = u - half, u + half, se_u
    lo, hi = max(lo, lower), min(hi, upper)
    if lo <= lower and hi >= upper:
        return FitParam(name, value, se, None, unit, log_space=log, at_bound=at_bound)
    ci = (lo, hi) if math.isfinite(lo) and math.isfinite(hi) else None
    return FitParam(name, value, se, ci, unit, log_space=log, at_bound=at_bound)


def _failed(
    model: str,
    spec: _models.ModelSpec,
    ps: ParameterSet,
    n: int,
    t0: float,
    why: str,
    geo: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> FitResult:
    names = ["scale", *ps.names]
    return FitResult(
        model=model,
        canonical=spec.name,
        params={},
        fixed=dict(ps.held),
        non_identifiable={},
        correlation_names=names,
        correlation=np.eye(len(names)),
        rmse=0.0,
        chi2=0.0,
        chi2_reduced=None,
        dof=n - len(names),
        n_points=n,
        aic=math.inf,
        bic=math.inf,
        converged=False,
        message=why,
        evaluations=0,
        seconds=time.perf_counter() - t0,
        error_bound=spec.error_bound,
        g_range=None,
        warnings=[f"fit failed: {why}"],
        theta_i=geo[0],
        theta_r=geo[1],
        phi_r=geo[2],
        ok=False,
    )


def _g_ranges(
    ti: np.ndarray, tr: np.ndarray, params: Mapping[str, float], informative: np.ndarray,
    colocated: bool = False,
) -> tuple[tuple[float, float] | None, tuple[float, float] | None]:
    """(min g, max g) of g = (2 pi sigma / lambda)^2 (cos ti + cos tr)^2 over every measurement and
    over the `informative` ones, for a model with sigma and wavelength, else (None, None);
    `colocated` (theta_r = theta_i everywhere, `is_colocated`): the cosines computed once."""
    if "sigma" not in params or "wavelength" not in params or ti.size == 0:
        return None, None
    ci = cosd(ti)
    g = roughness_g(params, ci, ci if colocated else cosd(tr))
    gi = g[informative]
    return (float(g.min()), float(g.max())), ((float(gi.min()), float(gi.max())) if gi.size else None)


def fit_models(
    models: Sequence[str],
    y: Sequence[float] | np.ndarray,
    stderr: Sequence[float] | np.ndarray,
    theta_i: Sequence[float] | np.ndarray,
    theta_r: Sequence[float] | np.ndarray | None = None,
    phi_r: Sequence[float] | np.ndarray | float | None = None,
    fixed: Mapping[str, float] | None = None,
    **options: Any,
) -> dict[str, FitResult]:
    """Fit every named model (keys as requested; aliases kept) with `fit_model`'s options, then
    add the regime warnings (regime.py). Unknown names raise ValueError before anything is fitted."""
    for name in models:
        model_spec(name)
    out = {name: fit_model(name, y, stderr, theta_i, theta_r, phi_r, fixed, **options) for name in models}
    regime_warnings(out)
    return out


def rank_by_aic(results: Mapping[str, FitResult]) -> list[tuple[str, float, float]]:
    """[(name, AIC, delta AIC)] best first, for the fits that succeeded."""
    ok = sorted(((n, r.aic) for n, r in results.items() if r.ok and math.isfinite(r.aic)), key=lambda t: t[1])
    if not ok:
        return []
    return [(n, a, a - ok[0][1]) for n, a in ok]

"""Identifiable combinations of a ridge model (registry `ModelKnowledge.ridge`: sigma, T, slope).

The fit runs in (ln sigma, ln slope) with T = sigma / slope tied, so
    var(ln T) = var(ln sigma) + var(ln slope) - 2 cov(ln sigma, ln slope)
and T is reported as a derived parameter with its log-space interval. When sigma is not
determined (se(ln sigma) > UNIDENTIFIED_LOG_SE, i.e. unknown beyond a factor ~1.6) sigma and T
are not separately identifiable: the registry's `identifiable` combinations that the data fix are
reported instead, the rest move to `non_identifiable` (values without error):

- "slope" = sigma / T, fixed alone in the very-rough regime (g >> 1);
- "T_eff" = sqrt(T^2 - 4 sigma^2): in the slightly-rough regime (g << 1) the co-located Eq. 3
  exp(-k^2 (4 sigma^2 cos^2 + T^2 sin^2)) = exp(-k^2 (4 sigma^2 + (T^2 - 4 sigma^2) sin^2)) fixes
  only T^2 - 4 sigma^2 (co-located geometry only; elsewhere the exponent has another structure).
"""

from __future__ import annotations

import math

import numpy as np

from analysis.fitting.parameters import ParameterSet
from analysis.fitting.problem import combination_variance
from analysis.fitting.result import FitParam
from analysis.models import ModelSpec

UNIDENTIFIED_LOG_SE = 0.5


def identifiable_combinations(
    spec: ModelSpec,
    ps: ParameterSet,
    params: dict[str, FitParam],
    natural: dict[str, float],
    coords: dict[str, float],
    jac: np.ndarray,
    cov: np.ndarray,
    sd_int: np.ndarray,
    s2: float,
    tq: float,
    dof: int,
    cond: float,
    warnings: list[str],
    colocated: bool,
) -> dict[str, float]:
    """Add the tied T to `params`, replace sigma / T by identifiable combinations where sigma is not
    determined (module docstring); returns the non-identifiable values. `params` and `warnings`
    are updated in place."""
    ridge = spec.knowledge.ridge
    names = ps.names
    if ridge is None or not ps.ties or ridge[2] not in names:
        return {}
    sig, t_name, slope = ridge
    tie = next(t for t in ps.ties if t.name == t_name)
    i, j = 1 + names.index(sig), 1 + names.index(slope)
    var_log = float(cov[i, i] + cov[j, j] - 2.0 * cov[i, j]) if dof > 0 else math.inf
    se_log = math.sqrt(max(var_log, 0.0)) if math.isfinite(var_log) else math.inf
    half = tq * se_log
    ok_se = math.isfinite(half) and half < 700.0
    t_val = natural[t_name]
    params[t_name] = FitParam(
        t_name,
        t_val,
        t_val * se_log if ok_se else None,
        (t_val * math.exp(-half), t_val * math.exp(half)) if ok_se else None,
        tie.unit,
        derived=True,
        log_space=True,
    )
    se_sigma = float(sd_int[i])
    if math.isfinite(se_sigma) and se_sigma <= UNIDENTIFIED_LOG_SE:
        return {}
    se_of = {slope: float(sd_int[j]), t_name: se_log}
    kept = [nm for nm in (slope, t_name) if math.isfinite(se_of[nm]) and se_of[nm] <= UNIDENTIFIED_LOG_SE]
    if not kept:  # neither is pinned down: keep the better one so the fit still says something
        kept = [min(se_of, key=lambda nm: se_of[nm] if math.isfinite(se_of[nm]) else math.inf)]
    non_ident: dict[str, float] = {}
    for nm in (sig, slope, t_name):
        if nm not in kept:
            non_ident[nm] = float(natural[nm]) if nm in natural else float(coords[nm])
            params.pop(nm)
    if kept == [slope] and "slope" in spec.knowledge.identifiable:
        why = (
            "only slope = sigma/T is reported: in the very-rough regime (g >> 1) the data fix the ratio alone"
        )
    elif kept == [t_name] and "T_eff" in spec.knowledge.identifiable and colocated:
        t_fit, sg = float(natural[t_name]), float(natural[sig])
        t2 = t_fit * t_fit - 4.0 * sg * sg
        non_ident[t_name] = t_fit
        tp = params.pop(t_name)
        if t2 > 0.0:
            t_eff = math.sqrt(t2)
            grad = np.zeros(jac.shape[1])  # gradient of T_eff in (ln sigma, ln slope)
            grad[i], grad[j] = t_eff, -t_fit * t_fit / t_eff
            var = combination_variance(jac, grad, s2) if dof > 0 else math.inf
            se = math.sqrt(var) if math.isfinite(var) and var >= 0.0 else None
            params["T_eff"] = FitParam(
                "T_eff",
                t_eff,
                se,
                None if se is None else (max(t_eff - tq * se, 0.0), t_eff + tq * se),
                tp.unit,
                derived=True,
            )
        why = (
            "in the slightly-rough regime (g << 1) the co-located curve depends on sigma and T only "
            "through T_eff = sqrt(T^2 - 4 sigma^2) (Eq. 3), which is reported instead"
        )
    else:
        why = f"reported: {', '.join(kept)}"
    warnings.append(
        f"sigma and T are not separately identifiable (se of log sigma {se_sigma:.3g}, "
        f"Jacobian condition {cond:.3g}); {why}"
    )
    return non_ident

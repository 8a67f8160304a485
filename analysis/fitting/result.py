"""What a fit returns: `FitParam` per parameter and `FitResult` (to_dict for report.json,
fit_report for a notebook, predict at any geometry). Numbers that are not finite become None in
`to_dict` (no NaN or infinity reaches a report)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from analysis import models as _models


def num(x: float | None) -> float | None:
    """A finite float or None."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class FitParam:
    """One fitted, fixed or derived parameter (natural units). stderr/ci95 None when unknown."""

    name: str
    value: float
    stderr: float | None
    ci95: tuple[float, float] | None
    unit: str = ""
    derived: bool = False
    log_space: bool = False
    at_bound: bool = False

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (finite numbers or null)."""
        return {
            "value": num(self.value),
            "stderr": num(self.stderr),
            "ci95": None if self.ci95 is None else [num(self.ci95[0]), num(self.ci95[1])],
            "unit": self.unit,
            "derived": self.derived,
            "at_bound": self.at_bound,
        }


def _floats(a: np.ndarray) -> list[float | None]:
    return [num(x) for x in np.asarray(a, dtype=float).ravel()]


@dataclass
class FitResult:
    """Everything one model's fit gives (analysis.fitting.fit module docstring).

    theta_i, theta_r, phi_r: each measurement's geometry (degrees, B-K convention); angles_deg is
    theta_i (kept for report.json readers of schema 1)."""

    model: str
    canonical: str
    params: dict[str, FitParam]
    fixed: dict[str, float]
    non_identifiable: dict[str, float]
    correlation_names: list[str]
    correlation: np.ndarray
    rmse: float
    chi2: float
    chi2_reduced: float | None
    dof: int
    n_points: int
    aic: float
    bic: float
    converged: bool
    message: str
    evaluations: int
    seconds: float
    error_bound: float | None
    g_range: tuple[float, float] | None
    warnings: list[str] = field(default_factory=list)
    g_informative: tuple[float, float] | None = None
    theta_i: np.ndarray = field(default_factory=lambda: np.zeros(0))
    theta_r: np.ndarray = field(default_factory=lambda: np.zeros(0))
    phi_r: np.ndarray = field(default_factory=lambda: np.zeros(0))
    predicted: np.ndarray = field(default_factory=lambda: np.zeros(0))
    residuals: np.ndarray = field(default_factory=lambda: np.zeros(0))
    shape_values: dict[str, float] = field(default_factory=dict)
    covariance_mode: str = "scaled"
    informative: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    ok: bool = True
    error_model: dict[str, Any] | None = None  # set when fitted with analysis.fitting.misfit

    @property
    def angles_deg(self) -> np.ndarray:
        """Incidence angles theta_i of the fitted measurements (degrees)."""
        return self.theta_i

    @property
    def colocated(self) -> bool:
        """Whether every fitted measurement was co-located (theta_r = theta_i, phi_r = 180 deg)."""
        return _models.is_colocated(self.theta_i, self.theta_r, self.phi_r)

    def predict(self, theta_i: Any, theta_r: Any = None, phi_r: Any = None) -> np.ndarray:
        """Fitted curve s f (normalised units) at angles in degrees; theta_r None: co-located;
        phi_r None: 180 deg (back-scatter). Non-finite model values become 0."""
        ti = np.clip(np.asarray(theta_i, dtype=np.float64), 0.0, 90.0)
        if not self.ok:
            return np.zeros(np.broadcast(ti, np.asarray(theta_r if theta_r is not None else 0.0)).shape)
        tr = None if theta_r is None else np.clip(np.asarray(theta_r, dtype=np.float64), 0.0, 90.0)
        phi = 180.0 if phi_r is None else phi_r
        s = self.params["scale"].value
        with np.errstate(all="ignore"):
            f = _models.prepare(self.canonical, ti, tr, phi)(**self.fixed, **self.shape_values)
        out = s * np.asarray(f, dtype=np.float64)
        return np.where(np.isfinite(out), out, 0.0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict of the report schema (docs/report-schema.md)."""
        return {
            "model": self.canonical,
            "params": {k: v.to_dict() for k, v in self.params.items()},
            "fixed": {k: num(v) for k, v in self.fixed.items()},
            "non_identifiable": {k: num(v) for k, v in self.non_identifiable.items()},
            "correlation": {
                "names": list(self.correlation_names),
                "matrix": [[num(x) for x in row] for row in np.asarray(self.correlation).tolist()],
            },
            "rmse": num(self.rmse),
            "chi2": num(self.chi2),
            "chi2_reduced": num(self.chi2_reduced),
            "dof": self.dof,
            "n_points": self.n_points,
            "aic": num(self.aic),
            "bic": num(self.bic),
            "converged": bool(self.converged),
            "message": self.message,
            "evaluations": self.evaluations,
            "seconds": round(float(self.seconds), 6),
            "error_bound": num(self.error_bound),
            "covariance": self.covariance_mode,
            "g_range": None if self.g_range is None else [num(self.g_range[0]), num(self.g_range[1])],
            "g_informative": None if self.g_informative is None else [num(x) for x in self.g_informative],
            "warnings": list(self.warnings),
            "angles_deg": _floats(self.theta_i),
            "theta_i_deg": _floats(self.theta_i),
            "theta_r_deg": _floats(self.theta_r),
            "phi_r_deg": _floats(self.phi_r),
            "predicted": _floats(self.predicted),
            "residuals": _floats(self.residuals),
            **({} if self.error_model is None else {"error_model": self.error_model}),
        }

    def fit_report(self) -> str:
        """A plain-text summary in the manner of lmfit's fit_report (for notebooks)."""
        lines = [
            f"[[Model]] {self.canonical}" + (f" (as {self.model})" if self.model != self.canonical else "")
        ]
        lines.append("[[Fit Statistics]]")
        red = "-" if self.chi2_reduced is None else f"{self.chi2_reduced:.6g}"
        lines += [
            f"    data points      = {self.n_points}",
            f"    variables        = {self.n_points - self.dof}",
            f"    chi-square       = {self.chi2:.6g}",
            f"    reduced chi-sq   = {red}",
            f"    Akaike info crit = {self.aic:.6g}",
            f"    Bayesian info crit = {self.bic:.6g}",
            f"    evaluations      = {self.evaluations}",
            f"    converged        = {self.converged} ({self.message})",
            f"    covariance       = {self.covariance_mode}",
        ]
        geo = "co-located" if self.colocated else "bidirectional"
        if self.theta_i.size:
            lines.append(
                f"    geometry         = {geo}, theta_i {self.theta_i.min():g}..{self.theta_i.max():g} deg"
            )
        lines.append("[[Variables]]")
        width = max([len(k) for k in self.params] + [len(k) for k in self.fixed] + [5])
        for name, p in self.params.items():
            se = "" if p.stderr is None else f" +/- {p.stderr:.6g}"
            rel = "" if p.stderr is None or p.value == 0 else f" ({100 * p.stderr / abs(p.value):.2f}%)"
            ci = "" if p.ci95 is None else f"  95% [{p.ci95[0]:.6g}, {p.ci95[1]:.6g}]"
            tag = " (derived)" if p.derived else ""
            unit = f" {p.unit}" if p.unit else ""
            lines.append(f"    {name:<{width}} = {p.value:.6g}{unit}{se}{rel}{ci}{tag}")
        for name, v in self.fixed.items():
            lines.append(f"    {name:<{width}} = {v:.6g} (fixed)")
        for name, v in self.non_identifiable.items():
            lines.append(f"    {name:<{width}} = {v:.6g} (not identifiable)")
        pairs = []
        names = self.correlation_names
        for a in range(len(names)):
            for b in range(a + 1, len(names)):
                c = float(self.correlation[a, b])
                if abs(c) > 0.1:
                    pairs.append((abs(c), f"    C({names[a]}, {names[b]}) = {c:+.4f}"))
        if pairs:
            lines.append("[[Correlations]] (unreported |C| < 0.100)")
            lines += [t for _, t in sorted(pairs, reverse=True)]
        if self.warnings:
            lines.append("[[Warnings]]")
            lines += [f"    {w}" for w in self.warnings]
        return "\n".join(lines)

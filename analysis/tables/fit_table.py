"""Fit a measurement table (analysis.tables.Table) with the session fitter and the misfit error
model, and build its report document (report.json, same schema as sessions).

Error model (`error_model`):
- "misfit" (default): sd_i^2 = se_i^2 + (rel yhat_i)^2 + abs^2 with rel, abs estimated by maximum
  likelihood (analysis.fitting.misfit); se_i = 0 when the table gives no stderr;
- "given": the table's stderr alone (refused for a table without one);
- "auto": as sessions' default, the stderr alone where a model passes the chi^2 test at p >= 1e-3,
  the misfit term where it is rejected (analysis.fitting.misfit, GOF_LEVEL); refused without stderr.
Models are ranked by the likelihood AIC of analysis.fitting.misfit (comparable across models that
each carry their own error model); BIC is reported beside it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from analysis.tables.data import Table

ERROR_MODELS = ("misfit", "given", "auto")
DEFAULT_MODELS = ("lambert", "oren-nayar", "vh-rough", "corrected-bk")


@dataclass
class TableFit:
    """A table's fits and the report document built from them."""

    table: Table
    fits: dict[str, Any]
    data: dict[str, Any]


def check_models(models: Sequence[str]) -> list[str]:
    """The model names, each resolved (ValueError with "did you mean" for an unknown one)."""
    from analysis.models import resolve

    names = [m.strip() for m in models if m.strip()]
    if not names:
        raise ValueError("--models: no model names given")
    for nm in names:
        resolve(nm)
    return names


def fit_table(
    table: Table,
    models: Sequence[str] = DEFAULT_MODELS,
    fixed: Mapping[str, float] | None = None,
    error_model: str = "misfit",
) -> TableFit:
    """Fit every model to the table and build the report document (module docstring)."""
    from analysis.fitting.misfit import fit_with_auto_error_model, fit_with_misfit, rank

    if error_model not in ERROR_MODELS:
        raise ValueError(f"--error-model {error_model!r}: choose from {', '.join(ERROR_MODELS)}")
    if error_model in ("given", "auto") and table.stderr is None:
        raise ValueError(
            f"{table.source.get('path', table.name)}: --error-model {error_model} needs a stderr column"
        )
    names = check_models(models)
    t0 = time.perf_counter()
    fits = {}
    for nm in names:
        if error_model == "auto":
            fits[nm] = fit_with_auto_error_model(
                nm, table.value, table.stderr, table.theta_i, table.theta_r, table.phi_r, fixed=fixed
            )
            continue
        fits[nm] = fit_with_misfit(
            nm,
            table.value,
            table.stderr,
            table.theta_i,
            table.theta_r,
            table.phi_r,
            fixed=fixed,
            estimate=error_model == "misfit",
        )
    _regime_warnings(fits)
    data = report_document(
        table,
        fits,
        names,
        error_model,
        dict(fixed or {}),
        time.perf_counter() - t0,
        rank(fits, "aic"),
        rank(fits, "bic"),
    )
    return TableFit(table, fits, data)


def _regime_warnings(fits: Mapping[str, Any]) -> None:
    """The fitter's regime checks over the plain fit results (they append to each fit's warnings)."""
    try:
        from analysis.fitting import regime_warnings
    except ImportError:  # a fitter without a separate regime check
        return
    regime_warnings({n: f.fit for n, f in fits.items()})


def _num(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def report_document(
    table: Table,
    fits: Mapping[str, Any],
    models: Sequence[str],
    error_model: str,
    fixed: Mapping[str, float],
    seconds: float,
    ranking: Sequence[tuple[str, float, float]],
    ranking_bic: Sequence[tuple[str, float, float]],
) -> dict[str, Any]:
    """report.json of a table (docs/report-schema.md, "Tables"): the session schema's keys with
    `session` describing the table, `source` its metadata, and per measurement row, theta_i,
    theta_r, phi_r, value, stderr, in_plane, valid and reason (excluded rows included)."""
    from analysis.report import SCHEMA_VERSION
    from analysis.report.schema import clean

    fits_json = {name: f.to_dict() for name, f in fits.items()}
    measurements = [{**m, "valid": True, "reason": ""} for m in table.measurement_dicts()]
    for ex in table.excluded:
        measurements.append({**ex.to_dict(), "valid": False})
    measurements.sort(key=lambda m: m["row"])
    warnings: list[str] = []
    src = table.source
    if str(src.get("overflow", "")).startswith("not checked"):
        warnings.append(f"saturation {src['overflow']}")
    if table.excluded:
        warnings.append(f"{len(table.excluded)} measurement(s) excluded (see measurements: reason)")
    for name, f in fits.items():
        warnings += [f"{name}: {w}" for w in getattr(f.fit, "warnings", [])]
        if f.ok and not f.error_model.converged:
            warnings.append(f"{name}: the error model did not converge in {f.error_model.iterations} refits")
    best = ranking[0][0] if ranking else None
    software = {"name": "goniorig"}
    try:
        from importlib.metadata import version

        software["version"] = version("goniorig")
    except Exception:  # noqa: BLE001 - an uninstalled checkout has no metadata
        pass
    data = {
        "schema": SCHEMA_VERSION,
        "generated": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "software": software,
        "session": {
            "id": table.name,
            "path": src.get("path", ""),
            "created": None,
            "status": "table",
            "config": {},
            "rig": {"geometry": "bidirectional table"},
        },
        "source": {**src, "excluded": len(table.excluded), "fitted": table.n},
        "analysis": {
            "models": list(models),
            "error_model": error_model,
            "fixed_params": dict(fixed),
            "ranking_criterion": "AIC from the full Gaussian likelihood with each model's error model",
            "seconds": round(float(seconds), 4),
        },
        "measurements": measurements,
        "fits": fits_json,
        "error_model": {name: f.error_model.to_dict() for name, f in fits.items()},
        "ranking": [{"model": n, "aic": _num(a), "delta_aic": _num(d)} for n, a, d in ranking],
        "ranking_bic": [{"model": n, "bic": _num(a), "delta_bic": _num(d)} for n, a, d in ranking_bic],
        "best_model": best,
        "best_model_bic": ranking_bic[0][0] if ranking_bic else None,
        "warnings": warnings,
        "ground_truth": None,
        "map": None,
    }
    return clean(data)

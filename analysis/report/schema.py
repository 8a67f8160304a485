"""report.json: building the document and writing both report files.

The schema is documented in docs/report-schema.md and versioned by SCHEMA_VERSION; fields are
only ever added. No NaN or infinity is written: a number that is not finite becomes null and the
reason is in `warnings` or the measurement's `reason`.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from analysis.outcome import AnalysisResult

SCHEMA_VERSION = "goniorig-report/1"


def num(x: Any) -> float | None:
    """A finite float, or None."""
    if x is None:
        return None
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def clean(obj: Any) -> Any:
    """Recursively replace non-finite floats by None and numpy scalars/arrays by Python values."""
    if isinstance(obj, Mapping):
        return {str(k): clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [clean(v) for v in obj]
    if hasattr(obj, "tolist") and not isinstance(obj, str | bytes):
        return clean(obj.tolist())
    if isinstance(obj, bool) or obj is None or isinstance(obj, str | int):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    return str(obj)


def _truth_slope(params: Mapping[str, Any]) -> float | None:
    if "slope" in params:
        return num(params["slope"])
    if "sigma" in params and "T" in params and num(params["T"]):
        return num(float(params["sigma"]) / float(params["T"]))
    return None


def compare_with_truth(
    ground_truth: Mapping[str, Any] | None, fits: Mapping[str, Any]
) -> dict[str, Any] | None:
    """The ground truth plus, per fit, every parameter both have: truth, value, ci95, within."""
    if not ground_truth:
        return None
    params = dict(ground_truth.get("params") or {})
    truth = {k: num(v) for k, v in params.items()}
    slope = _truth_slope(params)
    if slope is not None:
        truth.setdefault("slope", slope)
    comparison: dict[str, Any] = {}
    for name, r in fits.items():
        if not getattr(r, "ok", False):
            continue
        rows = {}
        for pname, tv in truth.items():
            p = r.params.get(pname)
            if p is None or tv is None:
                continue
            within = None if p.ci95 is None else bool(p.ci95[0] <= tv <= p.ci95[1])
            rows[pname] = {
                "truth": tv,
                "value": num(p.value),
                "ci95": None if p.ci95 is None else [num(p.ci95[0]), num(p.ci95[1])],
                "within_ci95": within,
            }
        if rows:
            comparison[name] = rows
    out = dict(clean(ground_truth))
    out["truth"] = truth
    out["comparison"] = comparison
    return out


def measurement_dict(m: Any) -> dict[str, Any]:
    """One measurement row of the schema."""
    return {
        "angle_deg": num(m.angle_deg),
        "measured_deg": num(m.measured_deg),
        "radiance": num(m.radiance),
        "radiance_stderr": num(m.radiance_stderr),
        "normalized": num(m.normalized),
        "stderr": num(m.stderr),
        "stderr_with_reference": num(m.stderr_with_reference),
        "pixels": int(m.pixels),
        "frames": int(m.frames),
        "visits": int(m.visits),
        "valid": bool(m.valid),
        "reason": str(m.reason),
        "saturated_fraction": num(m.saturated_fraction),
        "black_fraction": num(m.black_fraction),
        "drift_factor": num(m.drift_factor),
        "theta_i_deg": num(m.theta_i),
        "theta_r_deg": num(m.theta_r),
        "phi_r_deg": num(m.phi_r),
        "window": {"source": m.window_source, "bbox": list(m.window_bbox), "note": m.window_note},
    }


def build_report_data(result: AnalysisResult) -> dict[str, Any]:
    """The report.json document (docs/report-schema.md) of an analysis; each section of
    `analysis.report.sections.SECTIONS` fills its key and adds its warnings."""
    from analysis.report.sections import SECTIONS

    session_info, config, drift, outline = result.session_info, result.config, result.drift, result.outline
    geo = result.geometry
    session = {
        "id": str(session_info.get("id", "")),
        "path": str(session_info.get("path", "")),
        "created": session_info.get("created"),
        "status": session_info.get("status"),
        "config": clean(session_info.get("config_summary", {})),
        "rig": clean(session_info.get("rig", {})),
    }
    analysis = {
        "geometry": {**geo.to_dict(), "description": geo.describe()},
        "models": list(config.models),
        "reference_angle_deg": num(config.reference_angle_deg),
        "window_mode": config.window.mode,
        "margin_px": int(config.window.margin_px),
        "response": config.response,
        "fixed_params": clean(config.fixed_parameters()),
        "drift": None
        if drift is None
        else {
            "kind": drift.kind,
            "description": drift.describe(),
            "rate_per_s": num(drift.rate_per_s),
            "rate_se": num(drift.rate_se),
            "used": int(drift.n_used),
        },
        "sample_outline": None
        if outline is None
        else {
            "axis_x": num(outline.axis_x),
            "width_px": num(outline.width),
            "y0": int(outline.y0),
            "y1": int(outline.y1),
            "theta_deg": num(outline.theta_deg),
        },
        "seconds": round(float(result.seconds), 4),
    }
    data: dict[str, Any] = {
        "schema": SCHEMA_VERSION,
        "generated": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "software": clean(session_info.get("software", {"name": "goniorig"})),
        "session": session,
        "analysis": analysis,
        "measurements": [measurement_dict(m) for m in result.measurements],
        "visits": [
            {
                "step": v.step,
                "angle_deg": num(v.angle_deg),
                "measured_deg": num(v.measured_deg),
                "kind": v.kind,
                "sweep": v.sweep,
                "t": num(v.t),
                "frames": v.frames,
                "radiance": num(v.mean),
                "stderr": num(v.stderr),
                "valid": bool(v.stats.valid),
                "reason": v.stats.reason,
                "window_source": v.window.source,
            }
            for v in result.visits
        ],
        "fits": {name: clean(r.to_dict()) for name, r in result.fits.items()},
        "ranking": [{"model": n, "aic": num(a), "delta_aic": num(d)} for n, a, d in result.ranking],
        "best_model": result.best_model,
        "warnings": [str(w) for w in result.warnings],
        "ground_truth": compare_with_truth(result.ground_truth, result.fits),
    }
    for section in SECTIONS:
        value = clean(section.data(result, data))
        if section.key is not None:
            data[section.key] = value
        data["warnings"] += [str(w) for w in section.warnings(value)]
    return clean(data)


@dataclass
class Report:
    """An analysis and its written report: the report.json document and where the files went."""

    result: AnalysisResult
    data: dict[str, Any]
    json_path: Path | None = None
    html_path: Path | None = None
    # wall seconds of the steps that made it, by name (filled by whoever ran them, e.g.
    # gonio.commands.analyze.analyze_session: imports, read, map, analysis, fits, report)
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def fits(self) -> dict[str, Any]:
        """The analysis' fits (`analysis.fitting.FitResult` by requested name)."""
        return self.result.fits

    @property
    def best_model(self) -> str | None:
        """The best model by AIC."""
        return self.result.best_model

    @property
    def measurements(self) -> list[Any]:
        """The analysis' measurements."""
        return self.result.measurements

    @property
    def warnings(self) -> list[str]:
        """Every warning of the report (the analysis' and its sections')."""
        return list(self.data["warnings"])

    @property
    def seconds(self) -> float:
        """Time the analysis took (s), without writing."""
        return float(self.result.seconds)


def atomic_write(path: Path, text: str) -> None:
    """Write `text` to `path` through a fsynced temporary and a rename: never a half-written file."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def write_report(
    result: AnalysisResult, out_dir: Path | str | None, html: bool = True, figures: Future[Any] | None = None
) -> Report:
    """Build the report.json document of `result` and write report.json and (html=True)
    report.html into out_dir (created; None: write nothing); returns the Report. figures: the
    page's window-analysis figures of this result being drawn ahead
    (`analysis.report.html.draw_figures_ahead`), or None: drawn here."""
    from analysis.report.html import render_html

    data = build_report_data(result)
    if out_dir is None:
        return Report(result, data)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    json_path, html_path = out / "report.json", out / "report.html"
    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    if not html:
        atomic_write(json_path, text)
        return Report(result, data, json_path, None)
    # report.json is written and fsynced in a worker thread while the page is drawn (the fsync
    # waits on the disk, not the CPU); both are on disk when this returns, and its error is raised
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="report-json") as pool:
        written = pool.submit(atomic_write, json_path, text)
        page = render_html(data, result, figures)
        written.result()
    atomic_write(html_path, page)
    return Report(result, data, json_path, html_path)

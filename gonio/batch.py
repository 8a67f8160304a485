"""Batch fits through dask: many tables (CUReT samples) or many sessions, one report each, plus
one `summary.json` and an `index.html` that ranks the models per sample and links every report.

Scheduling: each item is one dask.delayed task. Local by default (dask's multiprocessing
scheduler, `workers` processes, default one per core: the fits are Python-bound, so threads would
serialise on the GIL); `scheduler="tcp://HOST:PORT"` runs the same tasks on a dask.distributed
cluster. A table task returns its report document and HTML page and the caller writes them, so a
remote cluster needs no shared disk; a session task reads the session and writes its report where
the worker runs (sessions live on disk: the workers must see the same paths). The tasks are
deterministic, so local and distributed runs give the same fits.

summary.json: {"schema": "goniorig-batch/1", "generated", "scheduler", "samples": [{"sample",
"name", "best_model", "best_model_bic", "report", "fits": {model: {aic, bic, delta_aic,
relative_rms, params: {name: {value, ci95, unit}}, error_model, warnings}}}]} in input order.
"""

from __future__ import annotations

import html
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from analysis.report.schema import atomic_write

SUMMARY_SCHEMA = "goniorig-batch/1"


def fit_table_task(table: Any, models: Sequence[str], error_model: str, page: bool = True) -> dict[str, Any]:
    """One table's fits as plain data: {"data": report document, "html": page or None}."""
    from analysis.tables.fit_table import fit_table
    from analysis.tables.report_page import render_table_html

    result = fit_table(table, models, error_model=error_model)
    return {"data": result.data, "html": render_table_html(result.data) if page else None}


def compute(tasks: Sequence[Any], scheduler: str | None = None, workers: int | None = None) -> list[Any]:
    """Run dask.delayed tasks: locally in `workers` processes (default: one per core, at most one
    per task), or on the dask.distributed scheduler at `scheduler` (an address)."""
    import dask

    if not tasks:
        return []
    if scheduler:
        try:
            from distributed import Client
        except ImportError:
            raise ValueError(
                "--scheduler needs dask.distributed: pip install 'goniorig[distributed]'"
            ) from None
        try:
            client = Client(scheduler, timeout="10s", set_as_default=False)
        except OSError as exc:
            raise ValueError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        try:
            return list(client.gather(client.compute(list(tasks))))
        finally:
            client.close()
    n = workers or len(os.sched_getaffinity(0))
    n = max(1, min(n, len(tasks)))
    if n == 1:
        return list(dask.compute(*tasks, scheduler="synchronous"))
    return list(dask.compute(*tasks, scheduler="processes", num_workers=n))


def _compact_fit(f: Mapping[str, Any], delta: float | None) -> dict[str, Any]:
    return {
        "aic": f.get("aic"),
        "bic": f.get("bic"),
        "delta_aic": delta,
        "relative_rms": f.get("relative_rms"),
        "converged": f.get("converged"),
        "params": {
            k: {"value": p.get("value"), "ci95": p.get("ci95"), "unit": p.get("unit", "")}
            for k, p in (f.get("params") or {}).items()
        },
        "non_identifiable": f.get("non_identifiable") or {},
        "error_model": f.get("error_model"),
        "warnings": f.get("warnings") or [],
        "seconds": f.get("seconds"),
    }


def summary_row(sample: Any, name: str, data: Mapping[str, Any], report: str) -> dict[str, Any]:
    """One entry of summary.json["samples"] from a report document."""
    deltas = {r["model"]: r.get("delta_aic") for r in data.get("ranking", [])}
    return {
        "sample": sample,
        "name": name,
        "best_model": data.get("best_model"),
        "best_model_bic": data.get("best_model_bic"),
        "report": report,
        "fits": {m: _compact_fit(f, deltas.get(m)) for m, f in (data.get("fits") or {}).items()},
    }




def write_summary(
    out: Path, rows: Sequence[Mapping[str, Any]], scheduler: str | None, seconds: float
) -> tuple[Path, Path]:
    """summary.json and index.html into `out`."""
    from analysis.report.schema import clean

    out.mkdir(parents=True, exist_ok=True)
    doc = clean(
        {
            "schema": SUMMARY_SCHEMA,
            "generated": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "scheduler": scheduler or "local processes",
            "seconds": round(seconds, 3),
            "samples": list(rows),
        }
    )
    js, ix = out / "summary.json", out / "index.html"
    atomic_write(js, json.dumps(doc, indent=2, allow_nan=False) + "\n")
    atomic_write(ix, index_html(doc))
    return js, ix


def _f(x: Any, digits: int = 4) -> str:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return "–"
    return f"{v:.{digits}g}" if math.isfinite(v) else "–"


def index_html(doc: Mapping[str, Any]) -> str:
    """The batch page: per sample, the models ranked by AIC (ΔAIC, relative RMS misfit, slope with
    its interval where the model has one) and a link to its report."""
    from analysis.report.html import CSS

    e = html.escape
    rows = []
    for s in doc.get("samples", []):
        fits = s.get("fits") or {}
        ranked = sorted(
            (m for m in fits if fits[m].get("delta_aic") is not None), key=lambda m: fits[m]["delta_aic"]
        ) + [m for m in fits if fits[m].get("delta_aic") is None]
        cells = []
        for m in ranked:
            f = fits[m]
            slope = (f.get("params") or {}).get("slope")
            ci = slope.get("ci95") if slope else None
            sl = (
                f", slope {_f(slope['value'], 3)}" + (f" [{_f(ci[0], 3)}, {_f(ci[1], 3)}]" if ci else "")
                if slope
                else ""
            )
            rr = f.get("relative_rms")
            pct = _f(None if rr is None else 100 * rr, 3)
            cells.append(
                f"{e(m)} (ΔAIC {_f(f.get('delta_aic'), 3)}, misfit {pct} %{sl})"
                if f.get("delta_aic") is not None
                else f"<span class=bad>{e(m)}: failed</span>"
            )
        link = f"<a href='{e(s.get('report', ''))}'>report</a>" if s.get("report") else "–"
        rows.append(
            f"<tr><td>{e(str(s.get('sample')))}</td><td class=l>{e(str(s.get('name')))}</td>"
            f"<td class=l>{e(str(s.get('best_model')))}</td>"
            f"<td class=l>{e(str(s.get('best_model_bic')))}</td>"
            f"<td class=l>{'<br>'.join(cells)}</td><td>{link}</td></tr>"
        )
    return (
        "<!DOCTYPE html><html lang=en><head><meta charset=utf-8><title>Batch fits</title>"
        f"<style>{CSS}</style></head><body><h1>Batch fits: {len(doc.get('samples', []))} samples</h1>"
        f"<p class=small>generated {e(str(doc.get('generated')))} · "
        f"scheduler {e(str(doc.get('scheduler')))} · "
        f"{_f(doc.get('seconds'), 4)} s. Models ranked by the AIC of the full likelihood (each with its "
        "own misfit error model); misfit = relative RMS of (measured − fitted) / measured.</p>"
        "<table><tr><th>sample</th><th class=l>name</th><th class=l>best (AIC)</th>"
        "<th class=l>best (BIC)</th>"
        "<th class=l>models, best first</th><th>report</th></tr>" + "".join(rows) + "</table></body></html>"
    )


def fit_tables(
    tables: Sequence[Any],
    out: Path,
    models: Sequence[str],
    error_model: str = "misfit",
    scheduler: str | None = None,
    workers: int | None = None,
    page: bool = True,
) -> list[dict[str, Any]]:
    """Fit every table in parallel (module docstring); write out/<key>/report.{json,html},
    out/summary.json and out/index.html; return the summary rows."""
    import dask

    from analysis.tables.fit_table import check_models
    from analysis.tables.report_page import write_files

    names = check_models(models)
    t0 = time.perf_counter()
    task = dask.delayed(fit_table_task, pure=True)
    results = compute([task(t, names, error_model, page) for t in tables], scheduler, workers)
    rows = []
    for t, res in zip(tables, results, strict=True):
        key = _key(t)
        write_files(out / key, res["data"], res["html"])
        rows.append(summary_row(t.source.get("sample", t.name), t.name, res["data"], f"{key}/report.html"))
    write_summary(out, rows, scheduler, time.perf_counter() - t0)
    return rows


def analyze_sessions(
    sessions: Sequence[Path],
    out: Path,
    session_task: Callable[[str, str, str | None, list[str]], dict[str, Any]],
    models: str | None = None,
    overrides: Sequence[str] = (),
    scheduler: str | None = None,
    workers: int | None = None,
) -> list[dict[str, Any]]:
    """Analyse several sessions in parallel with `session_task(session, out_dir, models, overrides)
    -> {"data": report document}` (gonio.commands.analyze.session_task: it writes the report into
    out_dir); reports into out/<session folder name>/, then out/summary.json and out/index.html;
    return the summary rows."""
    import dask

    keys = _unique([Path(s).resolve().name or "session" for s in sessions])
    t0 = time.perf_counter()
    task = dask.delayed(session_task, pure=True)
    results = compute(
        [
            task(str(Path(s).resolve()), str((out / k).resolve()), models, list(overrides))
            for s, k in zip(sessions, keys, strict=True)
        ],
        scheduler,
        workers,
    )
    rows = [
        summary_row(res["data"].get("session", {}).get("id") or k, str(s), res["data"], f"{k}/report.html")
        for s, k, res in zip(sessions, keys, results, strict=True)
    ]
    write_summary(out, rows, scheduler, time.perf_counter() - t0)
    return rows


def _key(table: Any) -> str:
    s = table.source.get("sample")
    return f"sample-{int(s):02d}" if isinstance(s, int) else str(table.name).replace("/", "_")


def _unique(keys: Sequence[str]) -> list[str]:
    out: list[str] = []
    for k in keys:
        c, i = k, 2
        while c in out:
            c, i = f"{k}-{i}", i + 1
        out.append(c)
    return out


def analyze_sessions_command(
    args: Any, session_task: Callable[[str, str, str | None, list[str]], dict[str, Any]]
) -> int:
    """`gonio analyze S1 S2 ... [--out DIR] [--scheduler ADDRESS]`: every session in parallel,
    reports in DIR/<session>/ (DIR default ./batch-analysis), DIR/summary.json, DIR/index.html."""
    if getattr(args, "map", None):
        raise ValueError("--map applies to one session at a time")
    for s in args.session:
        if not (Path(s) / "manifest.jsonl").exists():
            raise ValueError(f"{s}: not a session folder (no manifest.jsonl)")
    out = args.out if args.out is not None else Path.cwd() / "batch-analysis"
    rows = analyze_sessions(
        args.session, out, session_task, args.models, list(args.overrides), args.scheduler
    )
    for r in rows:
        print(f"{r['sample']}: best (AIC) {r['best_model']}")
    print(f"summary: {out / 'summary.json'}")
    print(f"index: {out / 'index.html'}")
    return 0

"""report.html of a measurement table: the session page's style and tables, with the
bidirectional section (analysis.report.bidirectional) in place of the session's plots."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from analysis.report.bidirectional import bidirectional_html
from analysis.report.html import esc, fmt, fmt_ci, params_table
from analysis.report.schema import atomic_write


def _summary(data: Mapping[str, Any]) -> str:
    fits = data.get("fits", {})
    src = data.get("source", {})
    lines = [
        f"<p><b>Source:</b> {esc(src.get('format'))} {esc(src.get('path'))}"
        + (f", sample {esc(src['sample'])} ({esc(src.get('name'))})" if src.get("sample") is not None else "")
        + f"; value: {esc(src.get('value'))}; {src.get('fitted')} measurements fitted, "
        f"{src.get('excluded')} excluded.</p>"
    ]
    for key, label in (("best_model", "AIC"), ("best_model_bic", "BIC")):
        best = data.get(key)
        lines.append(f"<p><b>Best model ({label}):</b> {esc(best) if best else 'none fitted'}</p>")
    best = data.get("best_model")
    if best in fits:
        f = fits[best]
        cells = ", ".join(
            f"{esc(k)} = {fmt(v['value'])} (95 % CI {fmt_ci(v['ci95'])})"
            for k, v in f["params"].items()
            if k != "scale"
        )
        lines.append(f"<p>{cells or 'no shape parameters'}</p>")
        em = (f.get("error_model") or {}).get("description")
        if em:
            lines.append(
                f"<p><b>Error model:</b> {esc(em)}. Intervals include the misfit: the fit's "
                "covariance uses these standard deviations.</p>"
            )
    return "<div class=box>" + "\n".join(lines) + "</div>"


def _ranking(data: Mapping[str, Any]) -> str:
    fits = data.get("fits", {})
    rows = []
    for i, r in enumerate(data.get("ranking", []), start=1):
        f = fits.get(r["model"], {})
        em = f.get("error_model") or {}
        rows.append(
            f"<tr><td>{i}</td><td class=l>{esc(r['model'])}</td><td>{fmt(r['aic'], 6)}</td>"
            f"<td>{fmt(r['delta_aic'])}</td><td>{fmt(f.get('bic'), 6)}</td>"
            f"<td>{fmt(None if f.get('relative_rms') is None else 100 * f['relative_rms'], 3)} %</td>"
            f"<td>{fmt(em.get('rel'), 3)}</td><td>{fmt(em.get('abs'), 3)}</td><td>{fmt(f.get('dof'))}</td>"
            f"<td>{'yes' if f.get('converged') else '<span class=bad>no</span>'}</td>"
            f"<td>{fmt(f.get('seconds'), 3)}</td></tr>"
        )
    ranked = {r["model"] for r in data.get("ranking", [])}
    rows += [
        f"<tr><td>–</td><td class=l>{esc(n)}</td><td colspan=9 class='l bad'>fit failed: "
        f"{esc(f.get('message'))}</td></tr>"
        for n, f in fits.items()
        if n not in ranked
    ]
    return (
        "<table><tr><th>#</th><th class=l>model</th><th>AIC</th><th>ΔAIC</th><th>BIC</th>"
        "<th>relative RMS misfit</th><th>rel</th><th>abs</th><th>dof</th><th>converged</th>"
        "<th>seconds</th></tr>"
        + "".join(rows)
        + "</table>"
    )


def _measurements(data: Mapping[str, Any]) -> str:
    rows = []
    for m in data.get("measurements", []):
        if m.get("valid"):
            rows.append(
                f"<tr><td>{m['row']}</td><td>{fmt(m['theta_i_deg'])}</td><td>{fmt(m['theta_r_deg'])}</td>"
                f"<td>{fmt(m['phi_r_deg'])}</td><td>{fmt(m['value'])}</td><td>{fmt(m.get('stderr'), 3)}</td>"
                f"<td>{'yes' if m.get('in_plane') else ''}</td><td class=l></td></tr>"
            )
        else:
            rows.append(
                f"<tr class=bad><td>{m['row']}</td><td colspan=6></td>"
                f"<td class=l>{esc(m['reason'])}</td></tr>"
            )
    return (
        "<table><tr><th>row</th><th>θi</th><th>θr</th><th>φr</th><th>value</th><th>s.e.</th><th>in plane</th>"
        "<th class=l>excluded because</th></tr>" + "".join(rows) + "</table>"
    )


def render_table_html(data: Mapping[str, Any]) -> str:
    """The whole page of a table's report as a string."""
    from analysis.report.html import CSS

    title = f"Roughness report — {data.get('session', {}).get('id') or 'table'}"
    warnings = data.get("warnings", [])
    meta = {k: data.get(k) for k in ("schema", "generated", "software", "source", "analysis")}
    parts = [
        "<!DOCTYPE html><html lang=en><head><meta charset=utf-8>",
        f"<title>{esc(title)}</title><style>{CSS}</style></head><body>",
        f"<h1>{esc(title)}</h1>",
        _summary(data),
        bidirectional_html(data),
        "<h2>Ranking (AIC of the full likelihood)</h2>",
        _ranking(data),
        "<h2>Parameters</h2>",
        params_table(data),
        "<h2>Measurements</h2>",
        _measurements(data),
        f"<h2>Warnings ({len(warnings)})</h2>",
        ("<ul class=warn>" + "".join(f"<li>{esc(w)}</li>" for w in warnings) + "</ul>")
        if warnings
        else "<p>none</p>",
        "<h2>Metadata</h2>",
        f"<pre>{esc(json.dumps(meta, indent=2, allow_nan=False))}</pre>",
        "</body></html>",
    ]
    return "\n".join(parts)


def write_files(out_dir: Path, data: Mapping[str, Any], page: str | None) -> tuple[Path, Path | None]:
    """report.json (and report.html when `page` is given) into out_dir, each written atomically."""
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = out_dir / "report.json"
    atomic_write(json_path, json.dumps(data, indent=2, allow_nan=False) + "\n")
    if page is None:
        return json_path, None
    html_path = out_dir / "report.html"
    atomic_write(html_path, page)
    return json_path, html_path



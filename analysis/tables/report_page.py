"""report.html of a measurement table: the session page's style and tables, with the
bidirectional section (analysis.report.bidirectional) in place of the session's plots."""

from __future__ import annotations

import html
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from analysis.report.bidirectional import bidirectional_html
from analysis.report.schema import atomic_write


def _e(x: Any) -> str:
    return html.escape(str(x))


def _f(x: Any, digits: int = 4) -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    try:
        return f"{float(x):.{digits}g}"
    except (TypeError, ValueError):
        return _e(x)


def _ci(ci: Any) -> str:
    return "–" if not ci else f"[{_f(ci[0])}, {_f(ci[1])}]"


def _summary(data: Mapping[str, Any]) -> str:
    fits = data.get("fits", {})
    src = data.get("source", {})
    lines = [
        f"<p><b>Source:</b> {_e(src.get('format'))} {_e(src.get('path'))}"
        + (f", sample {_e(src['sample'])} ({_e(src.get('name'))})" if src.get("sample") is not None else "")
        + f"; value: {_e(src.get('value'))}; {src.get('fitted')} measurements fitted, "
        f"{src.get('excluded')} excluded.</p>"
    ]
    for key, label in (("best_model", "AIC"), ("best_model_bic", "BIC")):
        best = data.get(key)
        lines.append(f"<p><b>Best model ({label}):</b> {_e(best) if best else 'none fitted'}</p>")
    best = data.get("best_model")
    if best in fits:
        f = fits[best]
        cells = ", ".join(
            f"{_e(k)} = {_f(v['value'])} (95 % CI {_ci(v['ci95'])})"
            for k, v in f["params"].items()
            if k != "scale"
        )
        lines.append(f"<p>{cells or 'no shape parameters'}</p>")
        em = (f.get("error_model") or {}).get("description")
        if em:
            lines.append(
                f"<p><b>Error model:</b> {_e(em)}. Intervals include the misfit: the fit's "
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
            f"<tr><td>{i}</td><td class=l>{_e(r['model'])}</td><td>{_f(r['aic'], 6)}</td>"
            f"<td>{_f(r['delta_aic'])}</td><td>{_f(f.get('bic'), 6)}</td>"
            f"<td>{_f(None if f.get('relative_rms') is None else 100 * f['relative_rms'], 3)} %</td>"
            f"<td>{_f(em.get('rel'), 3)}</td><td>{_f(em.get('abs'), 3)}</td><td>{_f(f.get('dof'))}</td>"
            f"<td>{'yes' if f.get('converged') else '<span class=bad>no</span>'}</td>"
            f"<td>{_f(f.get('seconds'), 3)}</td></tr>"
        )
    ranked = {r["model"] for r in data.get("ranking", [])}
    rows += [
        f"<tr><td>–</td><td class=l>{_e(n)}</td><td colspan=9 class='l bad'>fit failed: "
        f"{_e(f.get('message'))}</td></tr>"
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


def _params(data: Mapping[str, Any]) -> str:
    rows = []
    for name, f in data.get("fits", {}).items():
        for pname, p in f.get("params", {}).items():
            note = "derived" if p.get("derived") else ("at bound" if p.get("at_bound") else "")
            rows.append(
                f"<tr><td class=l>{_e(name)}</td><td class=l>{_e(pname)}</td><td>{_f(p['value'])}</td>"
                f"<td>{_f(p['stderr'])}</td><td>{_ci(p['ci95'])}</td><td class=l>{_e(p.get('unit', ''))}</td>"
                f"<td class=l>{note}</td></tr>"
            )
        for pname, v in f.get("non_identifiable", {}).items():
            rows.append(
                f"<tr><td class=l>{_e(name)}</td><td class=l>{_e(pname)}</td><td>({_f(v)})</td><td>–</td>"
                "<td>–</td><td></td><td class='l bad'>not identifiable alone</td></tr>"
            )
    return (
        "<table><tr><th class=l>model</th><th class=l>parameter</th><th>value</th><th>std. error</th>"
        "<th>95 % CI</th><th class=l>unit</th><th class=l>note</th></tr>" + "".join(rows) + "</table>"
    )


def _measurements(data: Mapping[str, Any]) -> str:
    rows = []
    for m in data.get("measurements", []):
        if m.get("valid"):
            rows.append(
                f"<tr><td>{m['row']}</td><td>{_f(m['theta_i_deg'])}</td><td>{_f(m['theta_r_deg'])}</td>"
                f"<td>{_f(m['phi_r_deg'])}</td><td>{_f(m['value'])}</td><td>{_f(m.get('stderr'), 3)}</td>"
                f"<td>{'yes' if m.get('in_plane') else ''}</td><td class=l></td></tr>"
            )
        else:
            rows.append(
                f"<tr class=bad><td>{m['row']}</td><td colspan=6></td><td class=l>{_e(m['reason'])}</td></tr>"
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
        f"<title>{_e(title)}</title><style>{CSS}</style></head><body>",
        f"<h1>{_e(title)}</h1>",
        _summary(data),
        bidirectional_html(data),
        "<h2>Ranking (AIC of the full likelihood)</h2>",
        _ranking(data),
        "<h2>Parameters</h2>",
        _params(data),
        "<h2>Measurements</h2>",
        _measurements(data),
        f"<h2>Warnings ({len(warnings)})</h2>",
        ("<ul class=warn>" + "".join(f"<li>{_e(w)}</li>" for w in warnings) + "</ul>")
        if warnings
        else "<p>none</p>",
        "<h2>Metadata</h2>",
        f"<pre>{_e(json.dumps(meta, indent=2, allow_nan=False))}</pre>",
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



"""report.html: one self-contained page (inline CSS, inline PNG plots, no script, no network)."""

from __future__ import annotations

import html
import json
import threading
from collections.abc import Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

from analysis.draw_lock import DRAW_LOCK
from analysis.outcome import AnalysisResult
from analysis.report import plots

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:24px;color:#222;
background:#fff;max-width:1100px}
h1{font-size:1.5em;margin-bottom:0.2em}h2{font-size:1.15em;border-bottom:1px solid #ccc;margin-top:1.6em}
table{border-collapse:collapse;font-size:0.85em;margin:0.5em 0}
td,th{border:1px solid #ccc;padding:3px 7px;text-align:right}th{background:#f0f0f0}
td.l,th.l{text-align:left}.bad{color:#b00}.ok{color:#070}.box{background:#f6f8fa;border:1px solid #ddd;
padding:10px 14px;border-radius:6px}img{max-width:100%}pre{background:#f6f8fa;padding:8px;
font-size:0.75em;overflow-x:auto}li{margin:2px 0}.warn li{color:#8a4b00}.small{font-size:0.85em;color:#555}
"""


def esc(x: Any) -> str:
    """x as HTML-escaped text."""
    return html.escape(str(x))


def fmt(x: Any, digits: int = 4) -> str:
    """A report number: "–" for null, yes/no, integers as they are, else `digits` significant."""
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    try:
        v = float(x)
    except (TypeError, ValueError):
        return esc(x)
    return f"{v:.{digits}g}"


def fmt_ci(ci: Any) -> str:
    """An interval as "[lo, hi]", "–" when there is none."""
    if not ci:
        return "–"
    return f"[{fmt(ci[0])}, {fmt(ci[1])}]"


def _summary(data: Mapping[str, Any], headlines: Sequence[str] = ()) -> str:
    best = data.get("best_model")
    fits = data.get("fits", {})
    geo = (data.get("analysis") or {}).get("geometry") or {}
    lines = [
        f"<p><b>Geometry:</b> {esc(geo.get('description') or 'co-located')}</p>",
        f"<p><b>Best model (AIC):</b> {esc(best) if best else 'none fitted'}</p>",
    ]
    if best and best in fits:
        p = fits[best]["params"]
        cells = ", ".join(
            f"{esc(k)} = {fmt(v['value'])} (95 % CI {fmt_ci(v['ci95'])})"
            for k, v in p.items()
            if k != "scale"
        )
        lines.append(f"<p>{cells or 'no shape parameters'}</p>")
    gt = data.get("ground_truth")
    if gt:
        truth = gt.get("truth", {})
        lines.append(
            f"<p><b>Ground truth</b> (simulated scene): model {esc(gt.get('model'))}, "
            + ", ".join(f"{esc(k)} = {fmt(v)}" for k, v in truth.items())
            + "</p>"
        )
        comp = gt.get("comparison", {})
        rows = []
        for model, params in comp.items():
            for pname, c in params.items():
                w = c.get("within_ci95")
                cls = "ok" if w else "bad"
                rows.append(
                    f"<tr><td class=l>{esc(model)}</td><td class=l>{esc(pname)}</td><td>{fmt(c['truth'])}"
                    f"</td><td>{fmt(c['value'])}</td><td>{fmt_ci(c['ci95'])}</td>"
                    f"<td class={cls}>{'yes' if w else ('no' if w is False else '–')}</td></tr>"
                )
        if rows:
            lines.append(
                "<table><tr><th class=l>model</th><th class=l>parameter</th><th>truth</th><th>fit</th>"
                "<th>95 % CI</th><th>truth inside</th></tr>" + "".join(rows) + "</table>"
            )
    lines += [h for h in headlines if h]
    return "<div class=box>" + "\n".join(lines) + "</div>"


def _ranking(data: Mapping[str, Any]) -> str:
    rows = []
    fits = data.get("fits", {})
    for i, r in enumerate(data.get("ranking", []), start=1):
        f = fits.get(r["model"], {})
        rows.append(
            f"<tr><td>{i}</td><td class=l>{esc(r['model'])}</td><td>{fmt(r['aic'], 6)}</td>"
            f"<td>{fmt(r['delta_aic'], 4)}</td><td>{fmt(f.get('bic'), 6)}</td><td>{fmt(f.get('rmse'))}</td>"
            f"<td>{fmt(f.get('chi2_reduced'))}</td><td>{fmt(f.get('dof'))}</td>"
            f"<td>{'yes' if f.get('converged') else '<span class=bad>no</span>'}</td>"
            f"<td>{fmt(f.get('seconds'), 3)}</td><td>{fmt(f.get('error_bound'), 2)}</td>"
            f"<td class=l>{_error_model_cell(f.get('error_model'))}</td></tr>"
        )
    failed = [n for n, f in fits.items() if n not in {r["model"] for r in data.get("ranking", [])}]
    extra = "".join(
        f"<tr><td>–</td><td class=l>{esc(n)}</td><td colspan=10 class='l bad'>fit failed: "
        f"{esc(fits[n].get('message'))}</td></tr>"
        for n in failed
    )
    return (
        "<table><tr><th>#</th><th class=l>model</th><th>AIC</th><th>ΔAIC</th><th>BIC</th><th>RMSE</th>"
        "<th>χ²/dof</th><th>dof</th><th>converged</th><th>seconds</th><th>error bound</th>"
        "<th class=l>error model (why)</th></tr>"
        + "".join(rows)
        + extra
        + "</table>"
    )


def _error_model_cell(em: Mapping[str, Any] | None) -> str:
    """Which error model a fit used and why (analysis.fitting.misfit; "measured" without one)."""
    if not em:
        return "measured standard errors"
    sel = em.get("selection") or {}
    if em.get("estimated"):
        what = f"misfit: rel {fmt(em.get('rel'), 3)}, abs {fmt(em.get('abs'), 3)}" + (
            "" if em.get("converged") else " <span class=bad>(not converged)</span>"
        )
    else:
        what = "measured standard errors"
    return what + (f"<br><small>{esc(sel['reason'])}</small>" if sel.get("reason") else "")


def params_table(data: Mapping[str, Any]) -> str:
    """The parameter table of report.json's fits: values, errors, intervals, fixed and
    non-identifiable parameters, g ranges (shared by the session and the table pages)."""
    rows = []
    for name, f in data.get("fits", {}).items():
        for pname, p in f.get("params", {}).items():
            note = "derived" if p.get("derived") else ("at bound" if p.get("at_bound") else "")
            rows.append(
                f"<tr><td class=l>{esc(name)}</td><td class=l>{esc(pname)}</td><td>{fmt(p['value'])}</td>"
                f"<td>{fmt(p['stderr'])}</td><td>{fmt_ci(p['ci95'])}</td><td class=l>{esc(p.get('unit', ''))}"
                f"</td><td class=l>{note}</td></tr>"
            )
        for pname, v in f.get("fixed", {}).items():
            rows.append(
                f"<tr><td class=l>{esc(name)}</td><td class=l>{esc(pname)}</td><td>{fmt(v)}</td>"
                "<td>–</td><td>–</td><td></td><td class=l>fixed</td></tr>"
            )
        for pname, v in f.get("non_identifiable", {}).items():
            rows.append(
                f"<tr><td class=l>{esc(name)}</td><td class=l>{esc(pname)}</td><td>({fmt(v)})</td>"
                "<td>–</td><td>–</td><td></td><td class='l bad'>not identifiable alone</td></tr>"
            )
        if f.get("g_range"):
            g = f["g_range"]
            rows.append(
                f"<tr><td class=l>{esc(name)}</td><td class=l>g over fitted angles</td>"
                f"<td colspan=3>{fmt(g[0])} … {fmt(g[1])}</td><td></td><td class=l>regime</td></tr>"
            )
    return (
        "<table><tr><th class=l>model</th><th class=l>parameter</th><th>value</th><th>std. error</th>"
        "<th>95 % CI</th><th class=l>unit</th><th class=l>note</th></tr>" + "".join(rows) + "</table>"
    )


def _correlations(data: Mapping[str, Any]) -> str:
    parts = []
    for name, f in data.get("fits", {}).items():
        c = f.get("correlation") or {}
        names = c.get("names") or []
        if len(names) < 2:
            continue
        head = "".join(f"<th>{esc(n)}</th>" for n in names)
        body = "".join(
            "<tr><th class=l>" + esc(n) + "</th>" + "".join(f"<td>{fmt(x, 3)}</td>" for x in row) + "</tr>"
            for n, row in zip(names, c.get("matrix") or [], strict=False)
        )
        parts.append(f"<p class=small><b>{esc(name)}</b></p><table><tr><th></th>{head}</tr>{body}</table>")
    return "".join(parts) or "<p class=small>no multi-parameter fits</p>"


def _measurements(data: Mapping[str, Any]) -> str:
    rows = []
    for m in data.get("measurements", []):
        cls = "" if m["valid"] else " class=bad"
        rows.append(
            f"<tr{cls}><td>{fmt(m['angle_deg'])}</td><td>{fmt(m['measured_deg'], 5)}</td>"
            f"<td>{fmt(m.get('theta_i_deg'), 5)}</td><td>{fmt(m.get('theta_r_deg'), 5)}</td>"
            f"<td>{fmt(m.get('phi_r_deg'), 4)}</td>"
            f"<td>{fmt(m['radiance'])}</td><td>{fmt(m['normalized'])}</td><td>{fmt(m['stderr'], 3)}</td>"
            f"<td>{m['pixels']}</td><td>{m['frames']}</td><td>{fmt(m['saturated_fraction'], 3)}</td>"
            f"<td>{fmt(m['black_fraction'], 3)}</td><td class=l>{esc(m['window']['source'])}</td>"
            f"<td>{'yes' if m['valid'] else 'no'}</td><td class=l>{esc(m['reason'])}</td></tr>"
        )
    return (
        "<table><tr><th>θ cmd</th><th>θ meas.</th><th>θi</th><th>θr</th><th>φr</th><th>radiance</th>"
        "<th>normalised</th><th>s.e.</th>"
        "<th>pixels</th><th>frames</th><th>saturated</th><th>black</th><th class=l>window</th><th>valid</th>"
        "<th class=l>reason</th></tr>" + "".join(rows) + "</table>"
    )


def _line_plots(result: AnalysisResult, ranking: Sequence[Mapping[str, Any]], geo: Any) -> tuple[str, str]:
    """fig7 and the residual plot of `result` (PNG data URIs)."""
    measurements, fits = result.measurements, result.fits
    stage = [m.measured_deg for m in measurements if m.valid]
    return (
        plots.fig7_plot(measurements, fits, ranking, geometry=geo),
        plots.residual_plot(fits, ranking, stage, geo),
    )


def draw_figures_ahead(result: AnalysisResult) -> Future[tuple[str, str, str]]:
    """Start drawing the report figures that depend only on the window analysis (fig7, the
    residual plot, the contact sheet) in a background thread, so that they are drawn while other
    work runs (`gonio analyze --map`: the map's fit, once `analyze()` has returned) instead of
    after it; returns their future, for `write_report(..., figures=)` of the same analysis (the
    same measurements, fits and visits: the same PNGs as drawn there). The line plots are drawn
    holding `analysis.draw_lock.DRAW_LOCK` (the map's PNGs are drawn beside them), the contact
    sheet after them without it. Not a daemon: a drawing whose report never comes ends on its own."""
    from analysis.models.geometry import RigGeometry

    # the ranking and the geometry as render_html reads them back from report.json
    ranking = [{"model": name} for name, _, _ in result.ranking]
    geo = RigGeometry.from_mapping(result.geometry.to_dict())
    done: Future[tuple[str, str, str]] = Future()

    def run() -> None:
        try:
            with DRAW_LOCK:  # beside the map's PNGs (`analysis.draw_lock`)
                fig7, residuals = _line_plots(result, ranking, geo)
            done.set_result((fig7, residuals, plots.contact_sheet(result.visits)))
        except BaseException as exc:  # noqa: BLE001 (`render_html` draws again and raises there)
            done.set_exception(exc)

    threading.Thread(target=run, name="report-figures").start()
    return done


def _figures(
    result: AnalysisResult,
    ranking: Sequence[Mapping[str, Any]],
    geo: Any,
    ahead: Future[tuple[str, str, str]] | None,
) -> tuple[str, str, str]:
    """fig7, the residual plot and the contact sheet of `result`: those drawn ahead (`ahead`, waited
    for) where they were drawn without an error, else drawn here, the contact sheet (numpy and
    OpenCV, which release the GIL) in a worker thread while the line plots are drawn (matplotlib,
    which holds it)."""
    if ahead is not None and ahead.exception() is None:
        return ahead.result()
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="contact-sheet") as pool:
        sheet = pool.submit(plots.contact_sheet, result.visits)
        fig7, residuals = _line_plots(result, ranking, geo)
        return fig7, residuals, sheet.result()


def render_html(
    data: Mapping[str, Any], result: AnalysisResult, figures: Future[tuple[str, str, str]] | None = None
) -> str:
    """The whole page as a string: the core parts, then each section of
    `analysis.report.sections.SECTIONS` (its headline in the summary box, its part after the
    correlation matrices). `data` is the report.json document of `result`."""
    from analysis.models.geometry import RigGeometry
    from analysis.report.sections import SECTIONS

    measurements, fits = result.measurements, result.fits
    session_info = result.session_info
    section_data = [data.get(sec.key) if sec.key else None for sec in SECTIONS]

    sess = data.get("session", {})
    ranking = data.get("ranking", [])
    geo = RigGeometry.from_mapping((data.get("analysis") or {}).get("geometry"))
    frames = session_info.get("frames") or [
        {"angle_deg": m.angle_deg, "measured_deg": m.measured_deg} for m in measurements
    ]
    commanded, measured = plots.stage_angles(frames)
    title = f"Roughness report — {sess.get('id') or 'session'}"
    warnings = data.get("warnings", [])
    warn_html = (
        ("<ul class=warn>" + "".join(f"<li>{esc(w)}</li>" for w in warnings) + "</ul>")
        if warnings
        else "<p>none</p>"
    )
    meta = {k: data.get(k) for k in ("schema", "generated", "software")}
    meta["session"] = sess
    meta["analysis"] = data.get("analysis")
    # first the angle plot, drawn ahead where `plots.angle_plot_ahead` was started (gonio analyze;
    # waited for here): the threads that draw beside other work (it, the figures below and the map's
    # PNGs) hold `analysis.draw_lock.DRAW_LOCK`, and `gonio analyze` has the map's PNGs written
    # before the report, so once the figures below are in, matplotlib is used by this thread alone
    angles = plots.angle_plot(commanded, measured) if commanded else None
    # then fig7, the residuals and the contact sheet (`figures`: drawn ahead by `draw_figures_ahead`,
    # waited for; else drawn here), before any section draws
    fig7, residuals, sheet = _figures(result, ranking, geo, figures)
    parts = [
        "<!DOCTYPE html><html lang=en><head><meta charset=utf-8>",
        f"<title>{esc(title)}</title><style>{CSS}</style></head><body>",
        f"<h1>{esc(title)}</h1>",
        f"<p class=small>generated {esc(data.get('generated'))} · status {esc(sess.get('status'))} · "
        f"{len(data.get('measurements', []))} angles · {len(fits)} models</p>",
        _summary(data, [sec.headline(d) for sec, d in zip(SECTIONS, section_data, strict=True)]),
        "<h2>Normalised radiance against incidence angle (Fig. 7)</h2>",
        f"<img alt='normalised radiance and models' src='{fig7}'>",
        "<h2>Residuals</h2>",
        f"<img alt='residuals' src='{residuals}'>",
        "<h2>Ranking (AIC)</h2>",
        _ranking(data),
        "<h2>Parameters</h2>",
        params_table(data),
        "<h2>Correlation matrices</h2>",
        "<p class=small>In the fitted coordinates (log space for positive parameters; sigma-T models use "
        "log sigma and log slope).</p>",
        _correlations(data),
        *[sec.html(d, result) for sec, d in zip(SECTIONS, section_data, strict=True)],
        "<h2>Measurements</h2>",
        _measurements(data),
        "<h2>Frames and detected windows</h2>",
        f"<img alt='contact sheet' src='{sheet}'>",
        "<h2>Commanded against measured angle</h2>",
        f"<img alt='angles' src='{angles}'>" if angles else "<p>no measured angles recorded</p>",
        f"<h2>Warnings ({len(warnings)})</h2>",
        warn_html,
        "<h2>Metadata</h2>",
        f"<pre>{esc(json.dumps(meta, indent=2, allow_nan=False))}</pre>",
        "</body></html>",
    ]
    return "\n".join(parts)

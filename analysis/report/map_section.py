"""The roughness map in the report: the `map` object of report.json and the "Roughness map"
section of report.html.

Input (`roughness_map`): a mapping with `summary` (the dict written to map_summary.json by
`analysis.maps.roughness_map`) and `files` ({key: path} of the map outputs, keys as in
`analysis.maps.MAP_FILES`), or `{"model": name, "error": reason}` when the map could not be made.

Agreement with the single-window fit of the same model (the report's `fits` entry whose canonical
model equals the map's; the map's own fit of its region-mean curve when the report has none). Every
term is a variance of an estimator; nothing is tuned on the sessions it judges:

    Δ = median_map − value_window − b,   u = sqrt(se_median² + se_window² + se_b²),
    agree ⇔ |Δ| ≤ 1.96 u

- se_median: the spread of the medians of a 4 × 4 grid of map blocks, sd(block medians) / √16
  (`slope.block_medians` in map_summary.json). Neighbouring pixels of a registered map are
  correlated (the texture, the resampling), so √(π/2) IQR / 1.349 / √count, the formula for
  independent pixels, is too small; it is the fallback when fewer than 4 blocks hold pixels.
- b: the per-pixel estimator's own bias, simulated by the map (`estimator_bias`: the region-mean
  model plus the measured noise, through the same solver; relative for the slope, absolute for n),
  0 when the map did not simulate it; se_b: its Monte-Carlo standard error,
  √(π/2) (IQR / 1.349) / √(simulated pixels).
Slope and, where the map fits it, n are compared.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

Z95 = 1.959963984540054
_MEDIAN_SE = math.sqrt(math.pi / 2.0)  # se(median) / (sd / sqrt(N)) for a normal distribution
_NORMAL_IQR = 1.3489795003921634  # IQR of the standard normal


def _num(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _canonical(name: str) -> str:
    from analysis.fitting import canonical_name

    try:
        return canonical_name(name)
    except ValueError:
        return name


def median_stderr(stats: Mapping[str, Any]) -> float | None:
    """Standard error of the map median (module docstring): from the block medians when at least
    4 blocks hold pixels, else the independent-pixel formula; None without at least 2 pixels."""
    count = int(stats.get("count") or 0)
    iqr = _num(stats.get("iqr"))
    blocks = [v for v in (_num(x) for x in stats.get("block_medians") or []) if v is not None]
    if len(blocks) >= 4:
        mean = sum(blocks) / len(blocks)
        sd = math.sqrt(sum((v - mean) ** 2 for v in blocks) / (len(blocks) - 1))
        return sd / math.sqrt(len(blocks))
    if count < 2 or iqr is None:
        return None
    return _MEDIAN_SE * (iqr / _NORMAL_IQR) / math.sqrt(count)


def _window_reference(
    model: str, fits: Mapping[str, Mapping[str, Any]], window_fit: Mapping[str, Any]
) -> tuple[str, str | None, dict[str, tuple[float | None, float | None]]]:
    """(source, fit key, {param: (value, stderr)}) of the single-window fit to compare with."""
    want = _canonical(model)
    for key, f in fits.items():
        if f.get("model") == want or _canonical(key) == want:
            params = f.get("params") or {}
            if "slope" in params:
                vals = {
                    p: (_num(params[p].get("value")), _num(params[p].get("stderr")))
                    for p in ("slope", "n")
                    if p in params
                }
                return "report fit", key, vals
    vals = {"slope": (_num(window_fit.get("slope")), _num(window_fit.get("slope_sigma")))}
    if "n" in window_fit:
        vals["n"] = (_num(window_fit.get("n")), _num(window_fit.get("n_sigma")))
    return "map region mean", None, vals


def compare(
    stats: Mapping[str, Any],
    value: float | None,
    stderr: float | None,
    bias: float = 0.0,
    bias_pixels: int = 0,
) -> dict[str, Any]:
    """One row of the comparison: map median against a window value (module docstring).

    bias: the per-pixel estimator's simulated bias (same unit as the median; 0: not simulated);
    bias_pixels: the simulated pixels it comes from (its standard error; 0: none)."""
    med = _num(stats.get("median")) if stats.get("count") else None
    se_med = median_stderr(stats)
    iqr = _num(stats.get("iqr"))
    se_b = _MEDIAN_SE * (iqr / _NORMAL_IQR) / math.sqrt(bias_pixels) if bias_pixels and iqr else 0.0
    row: dict[str, Any] = {
        "map_median": med,
        "map_median_stderr": se_med,
        "map_iqr": iqr,
        "window_value": value,
        "window_stderr": stderr,
        "estimator_bias": float(bias),
        "systematic": float(se_b),
        "difference": None,
        "uncertainty": None,
        "agree": None,
    }
    if med is None or value is None:
        return row
    row["difference"] = med - value
    if stderr is None or se_med is None:
        return row
    u = math.sqrt(se_med**2 + stderr**2 + se_b**2)
    row["uncertainty"] = u
    row["agree"] = bool(abs(med - value - bias) <= Z95 * u)
    return row


def map_report(
    roughness_map: Mapping[str, Any] | None, fits: Mapping[str, Mapping[str, Any]]
) -> dict[str, Any] | None:
    """The report.json `map` object (docs/report-schema.md), or None when no map was asked for.

    fits: the report's `fits` object (JSON form)."""
    if not roughness_map:
        return None
    if roughness_map.get("error"):
        return {"model": str(roughness_map.get("model")), "error": str(roughness_map["error"])}
    s = dict(roughness_map.get("summary") or {})
    files = {str(k): Path(v).name for k, v in (roughness_map.get("files") or {}).items()}
    model = str(s.get("model", roughness_map.get("model", "")))
    window_fit = dict(s.get("window_fit") or {})
    source, key, ref = _window_reference(model, fits, window_fit)
    comparison: dict[str, Any] = {"reference": source, "fit": key, "z": Z95}
    for p in ("slope", "n"):
        if p in ref and s.get(p) is not None and not (p == "n" and s.get("fixed_n") is not None):
            sim = s.get("estimator_bias") or {}
            raw = sim.get("slope_rel") if p == "slope" else sim.get("n")
            b = _num(raw) or 0.0
            med = _num((s[p] or {}).get("median")) or 0.0
            bias = b * med if p == "slope" else b
            pixels = int(sim.get("pixels") or 0) if raw is not None else 0
            comparison[p] = compare(s[p], *ref[p], bias=bias, bias_pixels=pixels)
    out = {
        "model": model,
        "block": s.get("block"),
        "shape": s.get("shape"),
        "angles_deg": s.get("angles_deg"),
        "geometry": s.get("geometry"),
        "sigma_calibration": s.get("sigma_calibration"),
        "valid_fraction": _num(s.get("valid_fraction")),
        "at_bound_fraction": _num(s.get("at_bound_fraction")),
        "fixed_n": _num(s.get("fixed_n")),
        "slope": s.get("slope"),
        "window_fit": window_fit,
        "comparison": comparison,
        "files": files,
        "timings": s.get("timings"),
    }
    if s.get("n") is not None:
        out["n"] = s["n"]
    return out


def map_warnings(data: Mapping[str, Any] | None) -> list[str]:
    """The warning lines of a `map` object: failure, disagreement with the window fit."""
    if not data:
        return []
    if data.get("error"):
        return [f"map {data.get('model')}: not made: {data['error']}"]
    comp = data.get("comparison") or {}
    out = []
    what = comp.get("fit") or "its region-mean curve"
    for p in ("slope", "n"):
        c = comp.get(p)
        if not c or c.get("agree") is not False:
            continue
        out.append(
            f"map {data.get('model')}: median {p} {c['map_median']:.4g} disagrees with the single-window "
            f"fit ({what}) {c['window_value']:.4g}: difference {c['difference']:+.3g} (estimator bias "
            f"{c.get('estimator_bias') or 0.0:+.3g}) beyond 1.96 x {c['uncertainty']:.3g} "
            "(combined standard error)"
        )
    return out


def _e(x: Any) -> str:
    return html.escape(str(x))


def _f(x: Any, digits: int = 4) -> str:
    v = _num(x)
    return "–" if v is None else f"{v:.{digits}g}"


def _png_uri(path: Path) -> str | None:
    try:
        raw = Path(path).read_bytes()
    except OSError:
        return None
    return "data:image/png;base64," + base64.b64encode(raw).decode("ascii")


def map_html(data: Mapping[str, Any] | None, roughness_map: Mapping[str, Any] | None) -> str:
    """The "Roughness map" section (empty string when no map was asked for)."""
    if not data:
        return ""
    head = f"<h2 id=roughness-map>Roughness map ({_e(data.get('model'))})</h2>"
    if data.get("error"):
        return head + f"<p class=bad>the map could not be made: {_e(data['error'])}</p>"
    parts = [head]
    shape = data.get("shape") or []
    block = data.get("block")
    fixed = f", n held at {_f(data['fixed_n'])}" if data.get("fixed_n") is not None else ""
    size = f"{shape[1]} × {shape[0]}" if len(shape) == 2 else "?"
    geo = data.get("geometry") or {}
    rig = geo.get("rig", "colocated")
    where = rig
    if rig == "bistatic":
        where = f"bistatic, camera {_f(geo.get('camera_angle_deg'))}° from the light"
    parts.append(
        f"<p class=small>{_e(data.get('model'))} fitted independently at every "
        f"{'pixel' if block == 1 else f'{_e(block)} × {_e(block)} block'} of the registered sample "
        f"({size} map, {len(data.get('angles_deg') or [])} angles{fixed}; geometry {_e(where)}).</p>"
    )
    files = dict((roughness_map or {}).get("files") or {})
    for key, alt in (("slope_png", "roughness map: slope"), ("n_png", "roughness map: n")):
        if key in files:
            uri = _png_uri(Path(files[key]))
            if uri is None:
                parts.append(f"<p class=bad>{_e(Path(files[key]).name)} could not be read</p>")
            else:
                parts.append(f"<img alt='{alt}' src='{uri}'>")
    comp = data.get("comparison") or {}
    ref = comp.get("fit")
    ref_label = (
        f"the report's single-window fit <b>{_e(ref)}</b>"
        if ref
        else "the map solver on the map region's mean curve"
    )
    vf = data.get("valid_fraction")
    ab = data.get("at_bound_fraction")
    vf_cell = f"{_f(None if vf is None else 100 * vf, 4)} %"
    rows = []
    for p in ("slope", "n"):
        c = comp.get(p) or {}
        stats = data.get(p) or {}
        if not stats:
            continue
        agree = c.get("agree")
        verdict = (
            "<td class=ok>yes</td>"
            if agree
            else ("<td class=bad>NO</td>" if agree is False else "<td>–</td>")
        )
        rows.append(
            f"<tr><td class=l>{_e(p)}</td><td>{_f(stats.get('median'))}</td>"
            f"<td>{_f(c.get('map_median_stderr'), 2)}</td><td>{_f(stats.get('iqr'), 3)}</td>"
            f"<td>{_f(stats.get('q25'))} … {_f(stats.get('q75'))}</td><td>{vf_cell}</td>"
            f"<td>{_f(c.get('window_value'))}</td><td>{_f(c.get('window_stderr'), 2)}</td>"
            f"<td>{_f(c.get('difference'), 3)}</td><td>{_f(c.get('uncertainty'), 2)}</td>{verdict}</tr>"
        )
    parts.append(
        "<table><tr><th class=l>parameter</th><th>map median</th><th>s.e.</th><th>IQR</th>"
        "<th>q25 … q75</th><th>valid fraction</th><th>window fit</th><th>s.e.</th>"
        "<th>median − window</th><th>combined s.e.</th><th>agree (95 %)</th></tr>"
        + "".join(rows)
        + "</table>"
    )
    parts.append(
        "<p class=small>Valid fraction: map pixels with enough usable angles; "
        f"{_f(None if ab is None else 100 * ab, 3)} % of them have a parameter at its bound. "
        f"Window fit: {ref_label}.</p>"
    )
    warns = map_warnings(data)
    if warns:
        parts.append("<ul class=warn>" + "".join(f"<li class=bad>{_e(w)}</li>" for w in warns) + "</ul>")
    wf = data.get("window_fit") or {}
    if ref and wf.get("slope") is not None:
        sig = f" ± {_f(wf.get('slope_sigma'), 2)}" if wf.get("slope_sigma") is not None else ""
        parts.append(
            f"<p class=small>The map solver on the mean curve of the map region gives slope "
            f"{_f(wf.get('slope'))}{sig}.</p>"
        )
    parts.append(
        "<p class=small>s.e. of the median: √(π/2)·(IQR/1.349)/√count (independent pixels; a lower "
        "bound for a registered map). Combined s.e.: both standard errors and a systematic error "
        "(0.1 %, or the map's simulated estimator bias when larger) "
        "of the per-pixel method, in quadrature. Agreement: |median − window| ≤ 1.96 × combined s.e. "
        "Files: " + ", ".join(_e(v) for k, v in sorted((data.get("files") or {}).items())) + ".</p>"
    )
    return "\n".join(parts)


def map_headline(data: Mapping[str, Any] | None) -> str:
    """One line for the report's summary box ('' without a map)."""
    if not data:
        return ""
    if data.get("error"):
        return f"<p><b>Roughness map</b> ({_e(data.get('model'))}): <span class=bad>not made</span></p>"
    s = data.get("slope") or {}
    if not s.get("count"):
        return f"<p><b>Roughness map</b> ({_e(data.get('model'))}): no pixel fitted</p>"
    c = (data.get("comparison") or {}).get("slope") or {}
    agree = c.get("agree")
    verdict = (
        "<span class=ok>agrees with</span>"
        if agree
        else ("<span class=bad>disagrees with</span>" if agree is False else "compared with")
    )
    model = _e(data.get("model"))
    return (
        f"<p><b>Roughness map</b> ({model}, <a href='#roughness-map'>below</a>): median slope "
        f"{_f(s.get('median'))}, IQR {_f(s.get('iqr'), 3)}; {verdict} the window fit "
        f"{_f(c.get('window_value'))}</p>"
    )

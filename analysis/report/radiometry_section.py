"""Radiometry in the report: the `radiometry` object of report.json and the "Radiometry" section
of report.html.

report.json `radiometry` (null when the analysis used no calibration, bracket or white standard):
- `response`: the linearisation: `mode` (srgb | linear | gamma | lut | file), for a file its
  `path`, `sha256`, `method`, `valid_codes`, `norm_code`, `exposures_s`, `camera`, `channels`,
  and `propagation` (analysis.radiometry.propagate: `members`, `inflation`, per angle the
  response's `rel_stderr` and `stderr` of the normalised value, per fit the response's standard
  error of each parameter, already included in the fit's errors; null for an old file);
- `flat`: `path`, `sha256`, `shape`, `frames`, and `correction`: per angle the mean of the flat
  field over that angle's window (the factor the window radiance was divided by);
- `hdr`: the bracketed visits: `visits`, `exposures_per_visit` (distinct exposure x gain);
- `white_reference`: `reflectance`, `uncertainty`, `angle_deg`, `radiance`, `stderr` (the visits'
  mean), `visits`, `visit_levels` (per visit `t_s`, `radiance`, `stderr`), `drift` (the lamp's
  drift between the first and last visits: `relative_change`, `stderr`, `per_minute`,
  `per_minute_stderr`, `span_s`, `corrected`, `by`; null with one visit), `factors` (per angle:
  reflectance_factor, stderr, ci95, brdf_sr, white_radiance; analysis.radiometry.white eqs.
  W1-W3) and `at_reference_angle`, the factor at the normalisation angle.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from analysis.radiometry.files import file_path
from analysis.report.plots import figure, png_uri


def _response(cfg: Any, camera: Mapping[str, Any] | None, warnings: list[str]) -> dict[str, Any]:
    mode = "file" if str(cfg.response).startswith("file:") else str(cfg.response)
    out: dict[str, Any] = {"mode": mode}
    if mode == "gamma":
        out["gamma"] = float(cfg.gamma)
    if mode != "file":
        return out
    from analysis.radiometry.response import read_response

    path = file_path(cfg.response, "analysis.response")
    curve, sha = read_response(path)
    if camera and curve.camera and dict(camera) != dict(curve.camera):
        differ = sorted(k for k in set(camera) | set(curve.camera) if camera.get(k) != curve.camera.get(k))
        warnings.append(
            f"response file {path} was recovered on another camera (identity differs in: "
            f"{', '.join(differ)}); its curve may not apply"
        )
    out.update(
        path=str(path),
        sha256=sha,
        method=curve.method,
        valid_codes=list(curve.valid_codes),
        norm_code=curve.norm_code,
        exposures_s=curve.exposures_s,
        camera=curve.camera,
        channels=[
            {"linear": curve.linear[:, c].tolist(), "uncertainty": curve.uncertainty[:, c].tolist()}
            for c in range(curve.channels)
        ],
    )
    return out


def _flat(cfg: Any, visits: Sequence[Any]) -> dict[str, Any] | None:
    if cfg.flat is None:
        return None
    from analysis.radiometry.flat import read_flat, window_correction

    path = file_path(cfg.flat, "analysis.flat")
    flat, sha = read_flat(path)
    correction = []
    for v in visits:
        if v.kind != "light":
            continue
        f = window_correction(flat, v.window.mask)
        correction.append({"angle_deg": float(v.angle_deg), "sweep": v.sweep, "factor": f})
    small = flat.flat[:: max(1, flat.shape[0] // 60), :: max(1, flat.shape[1] // 80)]
    return {
        "path": str(path),
        "sha256": sha,
        "shape": list(flat.shape),
        "frames": flat.meta.get("frames"),
        "min": float(flat.flat.min()),
        "max": float(flat.flat.max()),
        "median_stderr": float(np.median(flat.stderr)),
        "correction": correction,
        "thumbnail": np.round(small, 4).tolist(),
    }


def _hdr(records: Sequence[Any]) -> dict[str, Any] | None:
    by_step: dict[int, set[float]] = {}
    for r in records:
        if r.kind != "dark":
            by_step.setdefault(r.step, set()).add(round(float(r.exposure_s) * float(r.gain), 12))
    counts = [len(v) for v in by_step.values() if len(v) > 1]
    if not counts:
        return None
    return {"visits": len(counts), "exposures_per_visit": max(counts)}


def _times(rows: Sequence[Any], visits: Sequence[Any]) -> list[float | None]:
    """Each measurement row's time (s): the mean of its valid light visits' times."""
    by_angle: dict[float, list[float]] = {}
    for v in visits:
        if v.kind == "light" and v.stats.valid and v.t is not None:
            by_angle.setdefault(round(v.angle_deg, 6), []).append(float(v.t))
    return [
        float(np.mean(by_angle[round(m.angle_deg, 6)])) if round(m.angle_deg, 6) in by_angle else None
        for m in rows
    ]


def _white(
    cfg: Any,
    visits: Sequence[Any],
    rows: Sequence[Any],
    warnings: list[str],
    drift: Any = None,
    propagation: Mapping[str, Any] | None = None,
) -> dict[str, Any] | None:
    whites = [v for v in visits if v.kind == "white"]
    if not whites:
        return None
    std = cfg.white_reference
    if std is None:
        warnings.append(
            "white-reference visits recorded but analysis.white_reference.reflectance is not set: "
            "no absolute reflectance factor"
        )
        return None
    from analysis.radiometry.white import Z95, reflectance_factors, white_level

    ok = [v for v in whites if v.stats.valid]
    if not ok:
        reasons = "; ".join(dict.fromkeys(v.stats.reason for v in whites))
        warnings.append(f"white reference: no valid visit ({reasons}): no absolute reflectance factor")
        return None
    times = [v.t for v in ok]
    means = [v.mean for v in ok]
    ses = [v.stderr for v in ok]
    session_drift = drift is not None and getattr(drift, "kind", "none") != "none"
    if session_drift:  # every L already at the lamp level of drift.t0: bring the visits there too
        t = np.array([drift.t0 if x is None else x for x in times], dtype=float)
        d, _ = drift.factor(t)
        means = [m / float(f) for m, f in zip(means, d, strict=True)]
        ses = [s / float(f) for s, f in zip(ses, d, strict=True)]
    level = white_level(times, means, ses, interpolate=std.drift == "interpolate" and not session_drift)
    mean, se = level.at(None)
    angle = float(np.mean([v.measured_deg for v in ok]))
    factors = reflectance_factors(rows, level, angle, std.reflectance, std.uncertainty, _times(rows, visits))
    per_row = None if propagation is None else propagation.get("white_factor_rel_stderr")
    if per_row is not None and len(per_row) == len(factors):  # the response's error of L / L_w
        for f, u in zip(factors, per_row, strict=True):
            if u is None or f.get("reflectance_factor") is None:
                continue
            rf = f["reflectance_factor"]
            se = math.hypot(f["stderr"], rf * u)
            f.update(stderr=se, ci95=[rf - Z95 * se, rf + Z95 * se], response_rel_stderr=u)
    ref = min(factors, key=lambda f: abs(f["angle_deg"] - cfg.reference_angle_deg), default=None)
    shown = white_level(times, [v.mean for v in ok], [v.stderr for v in ok])  # as measured
    lamp = shown.drift()
    u_resp = None if propagation is None else propagation.get("white_drift_rel_stderr")
    if lamp is not None and u_resp is not None:  # the response's error of the visits' ratio
        extra = (1.0 + lamp["relative_change"]) * float(u_resp)
        grow = math.hypot(lamp["stderr"], extra) / lamp["stderr"] if lamp["stderr"] > 0 else 1.0
        lamp["stderr"] *= grow
        lamp["per_minute_stderr"] *= grow
        lamp["response_rel_stderr"] = float(u_resp)
    if lamp is not None and not session_drift and abs(lamp["relative_change"]) > 3.0 * lamp["stderr"]:
        warnings.append(
            f"white reference: the lamp drifted {100 * lamp['relative_change']:+.2f} ± "
            f"{100 * lamp['stderr']:.2f} % between the white visits; the normalised curve is not "
            "corrected for it (plan.reference_every or plan.return_sweep would)"
        )
    if lamp is not None:
        lamp["corrected"] = level.interpolate or session_drift
        lamp["by"] = (
            "white visits (eq. W3)"
            if level.interpolate
            else (
                "the session's drift correction" if session_drift else "none (analysis.white_reference.drift)"
            )
        )
    elif std.drift == "interpolate" and not session_drift:
        warnings.append(
            "white reference: one visit, the lamp's drift is not followed (plan.white_reference.before "
            "adds a visit before the sweep)"
        )
    return {
        "reflectance": float(std.reflectance),
        "uncertainty": float(std.uncertainty),
        "angle_deg": angle,
        "radiance": mean,
        "stderr": se,
        "visits": len(ok),
        "visit_levels": [
            {"t_s": t, "radiance": m, "stderr": s}
            for t, m, s in zip(times, [v.mean for v in ok], [v.stderr for v in ok], strict=True)
        ],
        "drift": lamp,
        "factors": factors,
        "at_reference_angle": ref,
    }


def radiometry_report(
    cfg: Any,
    records: Sequence[Any],
    visits: Sequence[Any],
    rows: Sequence[Any],
    warnings: list[str],
    camera: Mapping[str, Any] | None = None,
    propagation: Mapping[str, Any] | None = None,
    drift: Any = None,
) -> dict[str, Any] | None:
    """report.json's `radiometry` (module docstring); notes go to `warnings`. camera: the
    session's camera identity, compared with the response file's; propagation: the response
    error carried to the angles and fits (analysis.radiometry.propagate); drift: the session's
    light drift correction (analysis.normalise.Drift), which the white visits then share."""
    response = _response(cfg, camera, warnings)
    if response["mode"] == "file":
        response["propagation"] = None if propagation is None else dict(propagation)
        if propagation is None:
            warnings.append(
                "the response file keeps no subset curves: its uncertainty is not in the fits' errors "
                "(recover it again with gonio calibrate response)"
            )
    flat = _flat(cfg, visits)
    hdr = _hdr(records)
    white = _white(cfg, visits, rows, warnings, drift, propagation)
    if response["mode"] != "file" and flat is None and hdr is None and white is None:
        return None
    return {"response": response, "flat": flat, "hdr": hdr, "white_reference": white}


# ------------------------------------------------------------------------------------------ html
def response_plot(response: Mapping[str, Any]) -> str:
    """The recovered inverse response per channel with its 95 % band (log scale)."""
    fig = figure(7.0, 4.0)
    ax = fig.add_subplot(1, 1, 1)
    z = np.arange(256)
    lo, hi = response.get("valid_codes") or [0, 255]
    for c, ch in enumerate(response.get("channels") or []):
        g = np.asarray(ch["linear"], dtype=float)
        u = np.asarray(ch["uncertainty"], dtype=float)
        sel = (z >= lo) & (z <= hi) & (g > 0)
        ax.plot(z[sel], g[sel], "-", lw=1.2, label=f"channel {c}")
        ax.fill_between(z[sel], np.maximum(g[sel] - 1.96 * u[sel], 1e-6), g[sel] + 1.96 * u[sel], alpha=0.3)
    ax.set_yscale("log")
    ax.set_xlabel("code")
    ax.set_ylabel(f"linear signal (1 at code {response.get('norm_code')})")
    ax.set_title(f"inverse response ({response.get('method')}), valid codes {lo}..{hi}")
    ax.legend(fontsize=8)
    return png_uri(fig)


def flat_plot(flat: Mapping[str, Any]) -> str:
    """The flat field (thumbnail) and the correction factor at each angle's window."""
    fig = figure(10.0, 3.6)
    ax = fig.add_subplot(1, 2, 1)
    im = ax.imshow(np.asarray(flat["thumbnail"], dtype=float), cmap="viridis")
    fig.colorbar(im, ax=ax, shrink=0.8)
    ax.set_title("flat field (1 at the centre)")
    ax.set_xticks([])
    ax.set_yticks([])
    ax2 = fig.add_subplot(1, 2, 2)
    pts = [(c["angle_deg"], c["factor"]) for c in flat.get("correction") or [] if c.get("factor") is not None]
    if pts:
        ax2.plot([p[0] for p in pts], [p[1] for p in pts], "o-", ms=3)
    ax2.set_xlabel("angle (deg)")
    ax2.set_ylabel("mean flat over the window")
    ax2.set_title("correction at the window")
    return png_uri(fig)


def reflectance_plot(white: Mapping[str, Any]) -> str:
    """Absolute reflectance factor per angle with 95 % intervals."""
    fig = figure(7.0, 4.0)
    ax = fig.add_subplot(1, 1, 1)
    pts = [f for f in white.get("factors") or [] if f.get("reflectance_factor") is not None]
    if pts:
        x = [f["measured_deg"] for f in pts]
        y = [f["reflectance_factor"] for f in pts]
        e = [1.959963984540054 * f["stderr"] for f in pts]
        ax.errorbar(x, y, yerr=e, fmt="o", ms=3, capsize=2)
    ax.set_xlabel("angle (deg)")
    ax.set_ylabel("reflectance factor")
    ax.set_title(f"against the white standard (R = {white.get('reflectance')})")
    return png_uri(fig)


def _f(x: Any) -> str:
    return "–" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.4g}"


def radiometry_html(section: Mapping[str, Any] | None) -> str:
    """The "Radiometry" section of report.html ('' without radiometry)."""
    if not section:
        return ""
    parts = ["<h2>Radiometry</h2>"]
    resp = section.get("response") or {}
    if resp.get("mode") == "file":
        parts.append(
            f"<p>Response file {html.escape(str(resp.get('path')))} (sha256 "
            f"<code>{html.escape(str(resp.get('sha256')))}</code>), "
            f"method {html.escape(str(resp.get('method')))}, "
            f"{len(resp.get('exposures_s') or [])} exposures.</p>"
        )
        parts.append(f"<img alt='response curve' src='{response_plot(resp)}'>")
        prop = resp.get("propagation")
        if prop:
            rels = [a["rel_stderr"] for a in prop.get("angles") or [] if a.get("rel_stderr") is not None]
            per = "; ".join(
                f"{html.escape(name)}: " + ", ".join(f"{html.escape(k)} ± {_f(v)}" for k, v in ps.items())
                for name, ps in (prop.get("fits") or {}).items()
            )
            parts.append(
                f"<p>The curve's uncertainty ({prop.get('members')} subset curves, factor "
                f"{_f(prop.get('inflation'))}) is carried through every window and fit: up to "
                f"{_f(100 * max(rels) if rels else None)} % on a normalised value, correlated across "
                f"angles; in the fits' errors: {per or '–'}.</p>"
            )
        elif resp.get("mode") == "file":
            parts.append("<p>The response file keeps no subset curves: its error is not propagated.</p>")
    else:
        parts.append(f"<p>Linearisation: {html.escape(str(resp.get('mode')))} (assumed, not measured).</p>")
    flat = section.get("flat")
    if flat:
        parts.append(
            f"<p>Flat field {html.escape(str(flat['path']))} (sha256 <code>{html.escape(str(flat['sha256']))}"
            f"</code>), {flat.get('frames')} frames, range {_f(flat.get('min'))}..{_f(flat.get('max'))}.</p>"
        )
        parts.append(f"<img alt='flat field' src='{flat_plot(flat)}'>")
    hdr = section.get("hdr")
    if hdr:
        parts.append(
            f"<p>HDR: {hdr['visits']} bracketed visits, up to {hdr['exposures_per_visit']} exposures each, "
            "merged in linear space.</p>"
        )
    white = section.get("white_reference")
    if white:
        ref = white.get("at_reference_angle") or {}
        ci = ref.get("ci95") or [None, None]
        parts.append(
            f"<p>White standard R = {_f(white['reflectance'])} ± {_f(white['uncertainty'])} at "
            f"{_f(white['angle_deg'])} deg ({white['visits']} visit(s)). Reflectance factor at "
            f"{_f(ref.get('angle_deg'))} deg: {_f(ref.get('reflectance_factor'))} "
            f"(95 % CI {_f(ci[0])} .. {_f(ci[1])}), BRDF {_f(ref.get('brdf_sr'))} sr⁻¹.</p>"
        )
        lamp = white.get("drift")
        if lamp:
            parts.append(
                f"<p>Lamp drift between the first and last white visits ({_f(lamp['span_s'])} s apart): "
                f"{_f(100 * lamp['relative_change'])} ± {_f(100 * lamp['stderr'])} % "
                f"({_f(100 * lamp['per_minute'])} ± {_f(100 * lamp['per_minute_stderr'])} % per minute); "
                f"corrected by {html.escape(str(lamp.get('by')))}.</p>"
            )
        elif white.get("visits") == 1:
            parts.append("<p>One white visit: the lamp's drift is not followed.</p>")
        parts.append(f"<img alt='reflectance factor' src='{reflectance_plot(white)}'>")
    return "\n".join(parts)

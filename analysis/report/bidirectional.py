"""The "Bidirectional measurements" section of report.html: plots a person can read for data
measured at many (theta_i, theta_r, phi_r), from report.json alone (plain dicts).

Input: the report document (`data`): `measurements` (each with `theta_i_deg`, `theta_r_deg`,
`phi_r_deg`, `value`, `valid`, `in_plane`) and `fits` (each with `predicted` and `sd`, one entry per valid
measurement in order, and the likelihood `aic`), `ranking` (best first).

Figures (inline PNG):
- plane of incidence: the in-plane measurements (phi_r = 0 or 180 deg) grouped by the angle
  between light and camera in that plane (phase = theta_i - c, with the camera's in-plane angle c =
  theta_r on the light's side, -theta_r on the specular side), measured (markers) against fitted
  (lines, same geometries) over theta_i, one panel per model (the four best);
- measured against predicted at every geometry, one panel per model, the line y = x;
- standardised residuals (y - yhat) / sd against theta_i and against theta_r, for the best two
  models (sd from each fit's error model: under it these are ~ N(0, 1); the band is +-2).
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from analysis.report.plots import figure, png_uri
from analysis.report.section import Section

MAX_PANELS = 4
PHASE_ROUND_DEG = 0.5  # in-plane phase angles within this are one curve


def _valid(data: Mapping[str, Any]) -> dict[str, np.ndarray]:
    ms = [m for m in data.get("measurements", []) if m.get("valid")]
    cols = {k: np.array([float(m[f"{k}_deg"]) for m in ms]) for k in ("theta_i", "theta_r", "phi_r")}
    cols["value"] = np.array([float(m["value"]) for m in ms])
    cols["in_plane"] = np.array([bool(m.get("in_plane")) for m in ms], dtype=bool)
    return cols


def ranked_models(data: Mapping[str, Any]) -> list[str]:
    """Model names best first (data["ranking"]), then any other successful fit."""
    fits = data.get("fits", {})
    names = [r["model"] for r in data.get("ranking", []) if r.get("model") in fits]
    return names + [n for n, f in fits.items() if n not in names and f.get("predicted")]


def _arr(fit: Mapping[str, Any], key: str, n: int) -> np.ndarray | None:
    v = fit.get(key)
    if not v or len(v) != n:
        return None
    return np.array([np.nan if x is None else float(x) for x in v])


def phase_angle(theta_i: np.ndarray, theta_r: np.ndarray, phi_r: np.ndarray) -> np.ndarray:
    """In-plane angle between light and camera (deg): theta_i - c, c = theta_r on the light's side
    (cos phi_r < 0), -theta_r on the specular side."""
    c = np.where(np.cos(np.radians(phi_r)) < 0.0, theta_r, -theta_r)
    return theta_i - c


def plane_plot(data: Mapping[str, Any]) -> str | None:
    """Measured against fitted in the plane of incidence (module docstring); None without at
    least 3 in-plane measurements."""
    v = _valid(data)
    m = v["in_plane"]
    if int(m.sum()) < 3:
        return None
    fits = data.get("fits", {})
    names = [n for n in ranked_models(data) if _arr(fits[n], "predicted", m.size) is not None][:MAX_PANELS]
    if not names:
        return None
    ti, val = v["theta_i"][m], v["value"][m]
    phase = np.round(phase_angle(ti, v["theta_r"][m], v["phi_r"][m]) / PHASE_ROUND_DEG) * PHASE_ROUND_DEG
    groups = [p for p in np.unique(phase) if np.sum(phase == p) >= 2]
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    cols = min(2, len(names))
    rows = int(math.ceil(len(names) / cols))
    fig = figure(5.2 * cols, 3.8 * rows)
    for k, name in enumerate(names):
        ax = fig.add_subplot(rows, cols, k + 1)
        pred = _arr(fits[name], "predicted", m.size)[m]
        for j, p in enumerate(groups):
            g = np.flatnonzero(phase == p)
            g = g[np.argsort(ti[g])]
            color = cmap(j / max(len(groups) - 1, 1))
            ax.plot(ti[g], val[g], "o", ms=4, color=color, label=f"{p:g}°" if k == 0 else None)
            ax.plot(ti[g], pred[g], "-", lw=1.2, color=color)
        ax.set_title(f"{name}: markers measured, lines fitted", fontsize=9)
        ax.set_xlabel("θi (deg)")
        ax.set_ylabel("radiance (data units)")
        ax.grid(alpha=0.3)
        if k == 0 and groups:
            ax.legend(title="light–camera angle", fontsize=6, title_fontsize=7, ncol=2)
    fig.subplots_adjust(wspace=0.3, hspace=0.45)
    return png_uri(fig)


def scatter_plot(data: Mapping[str, Any]) -> str | None:
    """Measured against predicted at every geometry, colour = theta_i; None without a fit."""
    v = _valid(data)
    n = v["value"].size
    fits = data.get("fits", {})
    names = [nm for nm in ranked_models(data) if _arr(fits[nm], "predicted", n) is not None][:MAX_PANELS]
    if not names or n == 0:
        return None
    cols = min(2, len(names))
    rows = int(math.ceil(len(names) / cols))
    fig = figure(4.6 * cols, 4.0 * rows)
    y = v["value"]
    for k, name in enumerate(names):
        ax = fig.add_subplot(rows, cols, k + 1)
        p = _arr(fits[name], "predicted", n)
        ok = np.isfinite(p)
        sc = ax.scatter(p[ok], y[ok], c=v["theta_i"][ok], s=9, cmap="plasma", vmin=0, vmax=90)
        lo = float(min(np.min(y), np.min(p[ok]) if ok.any() else np.min(y)))
        hi = float(max(np.max(y), np.max(p[ok]) if ok.any() else np.max(y)))
        ax.plot([lo, hi], [lo, hi], "-", color="gray", lw=0.8)
        rr = fits[name].get("relative_rms")
        ax.set_title(
            f"{name}" + (f" (relative RMS misfit {100 * rr:.3g} %)" if rr is not None else ""), fontsize=9
        )
        ax.set_xlabel("predicted")
        ax.set_ylabel("measured")
        ax.grid(alpha=0.3)
        if k == len(names) - 1:
            fig.colorbar(sc, ax=ax, label="θi (deg)")
    fig.subplots_adjust(wspace=0.35, hspace=0.45)
    return png_uri(fig)


def residual_plot(data: Mapping[str, Any]) -> str | None:
    """Standardised residuals against theta_i and theta_r for the best two models."""
    v = _valid(data)
    n = v["value"].size
    fits = data.get("fits", {})
    names = [
        nm
        for nm in ranked_models(data)
        if _arr(fits[nm], "predicted", n) is not None and _arr(fits[nm], "sd", n) is not None
    ][:2]
    if not names or n == 0:
        return None
    fig = figure(10.0, 3.4 * len(names))
    for k, name in enumerate(names):
        z = (v["value"] - _arr(fits[name], "predicted", n)) / _arr(fits[name], "sd", n)
        for j, (key, label) in enumerate((("theta_i", "θi (deg)"), ("theta_r", "θr (deg)"))):
            ax = fig.add_subplot(len(names), 2, 2 * k + j + 1)
            ok = np.isfinite(z)
            ax.plot(v[key][ok], z[ok], "o", ms=3, alpha=0.7)
            for level in (-2.0, 0.0, 2.0):
                ax.axhline(level, color="gray", lw=0.8, ls="-" if level == 0 else "--")
            ax.set_xlabel(label)
            ax.set_ylabel("(y − ŷ) / sd")
            ax.set_title(f"{name}: standardised residuals", fontsize=9)
            ax.grid(alpha=0.3)
    fig.subplots_adjust(wspace=0.3, hspace=0.55)
    return png_uri(fig)


def _img(title: str, uri: str | None, note: str) -> str:
    if uri is None:
        return f"<h3>{html.escape(title)}</h3><p class=small>{html.escape(note)}</p>"
    return f"<h3>{html.escape(title)}</h3><img alt='{html.escape(title)}' src='{uri}'>"


def bidirectional_html(data: Mapping[str, Any], heading: str = "Bidirectional measurements") -> str:
    """The section (empty string when the report holds no bidirectional measurement)."""
    ms: Sequence[Mapping[str, Any]] = data.get("measurements", [])
    if not ms or "theta_r_deg" not in ms[0]:
        return ""
    v = _valid(data)
    parts = [
        f"<h2>{html.escape(heading)}</h2>",
        f"<p class=small>{v['value'].size} measurements fitted, {int(v['in_plane'].sum())} in the plane of "
        "incidence. Values are radiance in the data's units; the fits have a free scale.</p>",
        _img("In the plane of incidence", plane_plot(data), "fewer than 3 in-plane measurements"),
        _img("Measured against predicted, every geometry", scatter_plot(data), "no successful fit"),
        _img("Residuals against θi and θr", residual_plot(data), "no successful fit"),
    ]
    return "\n".join(parts)


def _colocated(m: Mapping[str, Any]) -> bool:
    return (
        abs(float(m["theta_r_deg"]) - float(m["theta_i_deg"])) < 1e-9
        and abs(math.cos(math.radians(float(m["phi_r_deg"]))) + 1.0) < 1e-12
    )


def session_data(document: Mapping[str, Any]) -> dict[str, Any] | None:
    """The section's input from a session's report document: its valid measurements (normalised
    radiance as `value`, stderr as every fit's `sd`) and fits; None when every measurement is
    co-located (the session report's own plots show those)."""
    valid = [
        m for m in document.get("measurements") or [] if m.get("valid") and m.get("theta_r_deg") is not None
    ]
    if not valid or all(_colocated(m) for m in valid):
        return None
    tol = math.sin(math.radians(0.001))
    meas = []
    for m in valid:
        ti, tr, pr = (float(m[k]) for k in ("theta_i_deg", "theta_r_deg", "phi_r_deg"))
        plane = abs(math.sin(math.radians(pr))) <= tol or ti == 0.0 or tr == 0.0
        meas.append(
            {
                "theta_i_deg": ti,
                "theta_r_deg": tr,
                "phi_r_deg": pr,
                "value": m.get("normalized"),
                "valid": True,
                "in_plane": plane,
            }
        )
    if any(m["value"] is None for m in meas):
        return None
    sd = [m.get("stderr") for m in valid]
    fits = {
        name: {"predicted": f.get("predicted"), "sd": sd}
        for name, f in (document.get("fits") or {}).items()
        if f.get("predicted") and len(f["predicted"]) == len(meas)
    }
    return {"measurements": meas, "fits": fits, "ranking": list(document.get("ranking") or [])}


class BidirectionalSection(Section):
    """The "Bidirectional measurements" part of a session report (bistatic or camera-on-normal
    rigs): report.json `bidirectional` holds the plotted values, null for co-located sessions.
    Table reports (`gonio fit`) call `bidirectional_html` on their whole document."""

    key = "bidirectional"

    def data(self, result: Any, document: Mapping[str, Any]) -> Any:
        """The plotted measurements and fits, or None (co-located)."""
        return session_data(document)

    def html(self, data: Any, result: Any) -> str:
        """The plots, or "" for a co-located session."""
        return bidirectional_html(data) if data else ""

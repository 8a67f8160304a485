"""Report figures as inline PNG (base64), drawn with matplotlib's Agg canvas (no pyplot state,
no display). Each function returns a `data:image/png;base64,...` URI."""

from __future__ import annotations

import base64
import io
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np


def figure(w: float, h: float) -> Any:
    """A matplotlib Figure (w x h inches, 100 dpi) on the Agg canvas: no GUI backend imported."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def png_uri(fig: Any) -> str:
    """The figure as a PNG data: URI, for a self-contained report.html."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _order(fits: Mapping[str, Any], ranking: Sequence[Mapping[str, Any]]) -> list[str]:
    ranked = [r["model"] for r in ranking if r["model"] in fits]
    return ranked + [n for n in fits if n not in ranked and getattr(fits[n], "ok", False)]


def fig7_plot(
    measurements: Sequence[Any],
    fits: Mapping[str, Any],
    ranking: Sequence[Mapping[str, Any]],
    title: str = "",
    geometry: Any = None,
) -> str:
    """Normalised radiance vs stage angle with error bars and every fitted model (the seed's Fig. 7),
    the models drawn at the geometry's (theta_i, theta_r, phi_r) of each stage angle (`geometry`:
    an `analysis.models.RigGeometry`, None for co-located)."""
    from analysis.models.geometry import COLOCATED

    geo = geometry if geometry is not None else COLOCATED
    fig = figure(8.0, 5.0)
    ax = fig.add_subplot(1, 1, 1)
    good = [m for m in measurements if m.valid]
    bad = [m for m in measurements if not m.valid]
    top = max([m.normalized + m.stderr for m in good] + [1.0])
    hi = max([m.measured_deg for m in good] + [5.0])
    dense = np.linspace(0.0, min(89.9, hi + 2.5), 300)
    cmap = _cmap(len(fits))
    for i, name in enumerate(_order(fits, ranking)):
        r = fits[name]
        y = r.predict(*geo.angles(dense))
        y = np.clip(y, -0.2 * top, 1.5 * top)
        ax.plot(dense, y, "-", lw=1.4, color=cmap(i), label=f"{name} (AIC {r.aic:.1f})")
    if good:
        ax.errorbar(
            [m.measured_deg for m in good],
            [m.normalized for m in good],
            yerr=[1.96 * m.stderr for m in good],
            fmt="o",
            color="black",
            ms=4,
            capsize=2,
            label="measured (±1.96 s.e.)",
            zorder=5,
        )
    if bad:
        ax.plot(
            [m.angle_deg for m in bad],
            [0.0] * len(bad),
            "x",
            color="red",
            ms=7,
            label="invalid (left out)",
            zorder=6,
        )
    ax.set_xlabel(_angle_label(geo))
    ax.set_ylabel("normalised radiance")
    ax.set_xlim(-2, 92)
    ax.set_ylim(-0.05 * top, 1.15 * top)
    ax.grid(alpha=0.3)
    _legend(ax, fontsize=7, loc="upper right")
    if title:
        ax.set_title(title, fontsize=10)
    return png_uri(fig)


def _legend(ax: Any, **kw: Any) -> None:
    """A legend only when something carries a label (matplotlib warns otherwise)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _cmap(n: int) -> Any:
    from matplotlib import colormaps

    base = colormaps["tab10" if n <= 10 else "tab20"]
    return lambda i: base(i % base.N)


def _angle_label(geo: Any) -> str:
    if geo.colocated:
        return "incidence angle θ (deg)"
    return f"stage angle θ (deg); {geo.rig} geometry: θi, θr, φr per angle in the measurements table"


def residual_plot(
    fits: Mapping[str, Any],
    ranking: Sequence[Mapping[str, Any]],
    stage_deg: Sequence[float] | None = None,
    geometry: Any = None,
) -> str:
    """Residuals (data - model) of every fit against the stage angle of the fitted measurements
    (`stage_deg`, in fit order; None: the fits' incidence angles)."""
    from analysis.models.geometry import COLOCATED

    geo = geometry if geometry is not None else COLOCATED
    fig = figure(8.0, 3.6)
    ax = fig.add_subplot(1, 1, 1)
    cmap = _cmap(len(fits))
    for i, name in enumerate(_order(fits, ranking)):
        r = fits[name]
        if not r.ok or r.angles_deg.size == 0:
            continue
        x = r.angles_deg if stage_deg is None or len(stage_deg) != r.residuals.size else stage_deg
        ax.plot(x, r.residuals, "o-", ms=3, lw=0.8, color=cmap(i), label=name)
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_xlabel(_angle_label(geo))
    ax.set_ylabel("residual (normalised units)")
    ax.grid(alpha=0.3)
    _legend(ax, fontsize=7, ncol=2)
    return png_uri(fig)


def contact_sheet(visits: Sequence[Any]) -> str:
    """Thumbnails of every light visit with its window outlined (green: valid, red: invalid)."""
    shown = [v for v in visits if v.thumb is not None and v.kind != "dark"]
    if not shown:
        fig = figure(4, 1)
        fig.text(0.5, 0.5, "no frames", ha="center")
        return png_uri(fig)
    cols = min(7, len(shown))
    rows = int(math.ceil(len(shown) / cols))
    fig = figure(1.6 * cols, 1.45 * rows)
    peak = max(float(np.percentile(v.thumb, 99.5)) for v in shown) or 1.0
    for k, v in enumerate(shown):
        ax = fig.add_subplot(rows, cols, k + 1)
        img = np.clip(v.thumb / peak, 0.0, 1.0) ** (1 / 2.2)
        ax.imshow(img, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
        m = v.thumb_mask
        if m is not None and m.shape == v.thumb.shape and m.any() and not m.all() and min(m.shape) >= 2:
            ax.contour(
                v.thumb_mask.astype(float),
                levels=[0.5],
                colors=["lime" if v.stats.valid else "red"],
                linewidths=0.8,
            )
        tag = "" if v.sweep == "forward" and v.kind == "light" else f" {v.kind[:3]}/{v.sweep[:3]}"
        ax.set_title(
            f"{v.angle_deg:g}°{tag}" + ("" if v.stats.valid else " ✗"),
            fontsize=7,
            color="black" if v.stats.valid else "red",
        )
        ax.set_xticks([])
        ax.set_yticks([])
    fig.subplots_adjust(wspace=0.05, hspace=0.3)
    return png_uri(fig)


def angle_plot(commanded: Sequence[float], measured: Sequence[float]) -> str:
    """Commanded against measured angle, and the difference."""
    fig = figure(8.0, 3.2)
    c = np.asarray(commanded, dtype=np.float64)
    m = np.asarray(measured, dtype=np.float64)
    ax1 = fig.add_subplot(1, 2, 1)
    ax1.plot(c, m, "o", ms=3)
    ax1.plot([0, 90], [0, 90], "-", color="gray", lw=0.8)
    ax1.set_xlabel("commanded (deg)")
    ax1.set_ylabel("measured (deg)")
    ax1.grid(alpha=0.3)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.plot(c, m - c, "o", ms=3)
    ax2.axhline(0.0, color="gray", lw=0.8)
    ax2.set_xlabel("commanded (deg)")
    ax2.set_ylabel("measured − commanded (deg)")
    ax2.grid(alpha=0.3)
    fig.subplots_adjust(wspace=0.35)
    return png_uri(fig)

"""Report figures as inline PNG (base64). Line plots are drawn with matplotlib's Agg canvas (no
pyplot state, no display), laid out by its tight layout engine and drawn once; the contact sheet is
one image composed with numpy and OpenCV (no subplots). Each function returns a
`data:image/png;base64,...` URI. PNGs are written by OpenCV at zlib level 3 (fast; lossless like any
PNG), the line plots without row filters."""

from __future__ import annotations

import base64
import io
import math
import threading
from collections.abc import Mapping, Sequence
from concurrent.futures import Future
from typing import Any

import numpy as np

from analysis.draw_lock import DRAW_LOCK

_PRELOAD: list[threading.Thread] = []  # the one matplotlib import started by `preload_matplotlib`


def _import_without_set_docstrings() -> None:
    """Import matplotlib's Figure and Agg canvas without writing the property tables of the
    `set()` docstrings of the artist classes they define (matplotlib.artist.kwdoc, called by
    `Artist.__init_subclass__` for every artist class: ~45 % of the import's CPU, 0.13-0.26 s
    measured in 3 interleaved pairs). Only where this import is the process's first of
    matplotlib.artist (a gonio command: nobody reads `help(Line2D.set)` there); `kwdoc` is restored
    afterwards, so artist classes defined later get full `set()` docstrings, but the property
    tables matplotlib caches for other docstrings (its "%(Line2D:kwdoc)s" entries) stay empty in
    this process. Docstrings only: the plots are the same."""
    import sys

    if "matplotlib.artist" in sys.modules:
        import matplotlib.backends.backend_agg  # noqa: F401
        import matplotlib.figure  # noqa: F401

        return
    import matplotlib.artist as artist

    kwdoc = artist.kwdoc
    artist.kwdoc = lambda _artist: ""
    try:
        import matplotlib.backends.backend_agg  # noqa: F401
        import matplotlib.figure  # noqa: F401
    finally:
        artist.kwdoc = kwdoc


def preload_matplotlib() -> None:
    """Start importing matplotlib's Figure and Agg canvas in a background thread (once), so that the
    import (~0.4-0.7 s of CPU) overlaps the work done before the report is drawn: frame decoding
    and image kernels release the GIL; the artists' `set()` docstrings are not written
    (`_import_without_set_docstrings`). Called by the gonio commands only. `figure` imports them as
    usual: an import still running is waited for (Python's module lock), one that failed is
    retried there and raises there. Not a daemon: the interpreter never exits mid-import."""
    if _PRELOAD:
        return

    def run() -> None:
        try:
            _import_without_set_docstrings()
        except Exception:  # noqa: BLE001 (the main thread's own import reports it)
            pass

    thread = threading.Thread(target=run, name="matplotlib-import")
    _PRELOAD.append(thread)
    thread.start()


PNG_COMPRESS_LEVEL = 3  # zlib level: about as small as level 6 and faster; level 9 is ~7x slower


# margins of the report's own line plots (inches: left, right, bottom, top), room for the tick and
# axis labels, the offset text and a title; fixed margins cost one draw, a layout engine ~1.7 draws
MARGINS_IN = (0.8, 0.15, 0.55, 0.4)


def figure(w: float, h: float, margins: tuple[float, float, float, float] | None = None) -> Any:
    """A matplotlib Figure (w x h inches, 100 dpi) on the Agg canvas: no GUI backend imported.

    margins (inches: left, right, bottom, top; one axes or a row of them): fixed subplot margins;
    None: the tight layout engine keeps the labels inside the figure (the sections' figures)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=100, layout=None if margins else "tight")
    FigureCanvasAgg(fig)
    if margins:
        left, right, bottom, top = margins
        fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h)
    return fig


def png_uri(fig: Any) -> str:
    """The figure as a PNG data: URI, for a self-contained report.html. A figure with fixed margins
    (`figure(..., margins)`) is drawn once on its Agg canvas (the pixels `savefig` writes at the
    figure's 100 dpi) and encoded by OpenCV without PNG's row filters (`image_uri(unfiltered=True)`:
    ~4 ms for an 800 x 500 plot where Pillow's adaptive filters took ~12 ms, the file ~5 % larger;
    measured); one with a layout engine goes through `savefig` (which lays it out before drawing)."""
    import cv2  # the channel order and PNG encoding only

    if fig.get_layout_engine() is not None:  # savefig lays it out before its draw: its own pixels
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
        return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    return image_uri(cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA), unfiltered=True)


def image_uri(image: np.ndarray, unfiltered: bool = False) -> str:
    """A uint8 image (H x W grey, or H x W x 3 or 4 in OpenCV's BGR(A) order) as a PNG data: URI;
    unfiltered: no PNG row filter (faster; flat line plots compress about as well)."""
    import cv2  # PNG encoding only

    params = [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESS_LEVEL]
    if unfiltered:
        params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
    ok, data = cv2.imencode(".png", image, params)
    if not ok:
        raise ValueError(f"PNG encoding failed for an image of shape {image.shape}")
    return "data:image/png;base64," + base64.b64encode(data.tobytes()).decode("ascii")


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
    fig = figure(8.0, 5.0, MARGINS_IN)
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
    fig = figure(8.0, 3.6, MARGINS_IN)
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


# the contact sheet's layout (pixels) and colours (BGR)
SHEET_COLUMNS = 7
SHEET_PAD = 6
SHEET_LABEL = 16
VALID_BGR = (0, 200, 0)
INVALID_BGR = (0, 0, 220)


def _outline(mask: np.ndarray) -> np.ndarray:
    """The mask's boundary pixels: in the mask with a 4-neighbour outside it (or on the edge)."""
    m = np.pad(mask, 1, constant_values=False)
    inner = m[1:-1, 1:-1] & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
    return mask & ~inner


def _label(v: Any) -> str:
    """'45 deg' (plus ' ref/for' for a non-light or return visit and ' x' when invalid): Hershey
    fonts are ASCII."""
    tag = "" if v.sweep == "forward" and v.kind == "light" else f" {v.kind[:3]}/{v.sweep[:3]}"
    return f"{v.angle_deg:g} deg{tag}" + ("" if v.stats.valid else " x")


def contact_sheet(visits: Sequence[Any]) -> str:
    """Thumbnails of every light visit with its window outlined (green: valid, red: invalid), as
    one image: grey levels clip(thumb / p99.5, 0, 1)^(1/2.2) with p99.5 the largest 99.5th
    percentile over the thumbnails, the angle under each, up to SHEET_COLUMNS per row."""
    import cv2  # drawing text and PNG encoding only

    shown = [v for v in visits if v.thumb is not None and v.kind != "dark"]
    if not shown:
        sheet = np.full((40, 200, 3), 255, np.uint8)
        cv2.putText(sheet, "no frames", (60, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        return image_uri(sheet)
    th = max(v.thumb.shape[0] for v in shown)
    tw = max(v.thumb.shape[1] for v in shown)
    cols = min(SHEET_COLUMNS, len(shown))
    rows = int(math.ceil(len(shown) / cols))
    cell_w, cell_h = tw + SHEET_PAD, th + SHEET_LABEL + SHEET_PAD
    sheet = np.full((rows * cell_h + SHEET_PAD, cols * cell_w + SHEET_PAD, 3), 255, np.uint8)
    peak = max(float(np.percentile(v.thumb, 99.5)) for v in shown) or 1.0
    for k, v in enumerate(shown):
        x0 = SHEET_PAD + (k % cols) * cell_w
        y0 = SHEET_PAD + (k // cols) * cell_h
        h, w = v.thumb.shape[:2]
        grey = np.clip(v.thumb / peak, 0.0, 1.0) ** (1 / 2.2)
        cell = sheet[y0 : y0 + h, x0 : x0 + w]
        cell[:] = np.round(255.0 * grey).astype(np.uint8)[:, :, None]
        m = v.thumb_mask
        colour = VALID_BGR if v.stats.valid else INVALID_BGR
        if m is not None and m.shape == v.thumb.shape and m.any() and not m.all() and min(m.shape) >= 2:
            cell[_outline(m)] = colour
        text = (0, 0, 0) if v.stats.valid else INVALID_BGR
        cv2.putText(sheet, _label(v), (x0, y0 + th + SHEET_LABEL - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, text, 1,
                    cv2.LINE_AA)
    return image_uri(sheet)


def stage_angles(frames: Sequence[Mapping[str, Any]]) -> tuple[list[float], list[float]]:
    """(commanded, measured) stage angles (deg) of the frames whose measured angle was recorded
    (the reader's frame summaries: `angle_deg`, `measured_deg`): `angle_plot`'s data."""
    kept = [f for f in frames if f.get("measured_deg") is not None]
    return [float(f["angle_deg"]) for f in kept], [float(f["measured_deg"]) for f in kept]


# angle plots being drawn ahead (`angle_plot_ahead`), keyed by their data
_AHEAD: dict[tuple[tuple[float, ...], tuple[float, ...]], Future[str]] = {}


def _angle_key(commanded: Sequence[float], measured: Sequence[float]) -> tuple[tuple[float, ...], ...]:
    return tuple(float(c) for c in commanded), tuple(float(m) for m in measured)


def angle_plot_ahead(commanded: Sequence[float], measured: Sequence[float]) -> None:
    """Start drawing `angle_plot(commanded, measured)` in a background thread: its data is the
    session's, known before any frame is decoded, so the drawing (~0.08 s of CPU, after
    matplotlib's import, which the thread waits for) overlaps the frames instead of following the
    fits. `angle_plot` with the same data then returns that image (the same PNG). Not a daemon."""
    key = _angle_key(commanded, measured)
    if key in _AHEAD or not key[0]:
        return
    done: Future[str] = Future()

    def run() -> None:
        try:
            done.set_result(_draw_angle_plot(*key))
        except BaseException as exc:  # noqa: BLE001 (`angle_plot` draws again and raises there)
            done.set_exception(exc)

    _AHEAD[key] = done
    threading.Thread(target=run, name="angle-plot").start()


def angle_plot(commanded: Sequence[float], measured: Sequence[float]) -> str:
    """Measured minus commanded angle against the commanded one (one axes: the measured angles
    themselves are in the measurements table), the largest deviation in the title; the image
    `angle_plot_ahead` drew for the same data when it did (waited for while being drawn)."""
    ahead = _AHEAD.pop(_angle_key(commanded, measured), None)
    if ahead is not None and ahead.exception() is None:
        return ahead.result()
    return _draw_angle_plot(commanded, measured)


def _draw_angle_plot(commanded: Sequence[float], measured: Sequence[float]) -> str:
    with DRAW_LOCK:  # drawn ahead beside the map's PNGs (`analysis.draw_lock`)
        return _angle_figure(commanded, measured)


def _angle_figure(commanded: Sequence[float], measured: Sequence[float]) -> str:
    fig = figure(8.0, 3.2, MARGINS_IN)
    c = np.asarray(commanded, dtype=np.float64)
    d = np.asarray(measured, dtype=np.float64) - c
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(c, d, "o", ms=3)
    ax.axhline(0.0, color="gray", lw=0.8)
    ax.set_xlabel("commanded (deg)")
    ax.set_ylabel("measured − commanded (deg)")
    if d.size:
        ax.set_title(f"largest |measured − commanded| {float(np.max(np.abs(d))):.3g} deg", fontsize=9)
    ax.grid(alpha=0.3)
    return png_uri(fig)

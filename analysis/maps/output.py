"""Map outputs: 32-bit float TIFFs (tifffile), colour-mapped PNGs with a colour bar (matplotlib
Agg canvas, no global backend switch), and the JSON summary (written by the caller)."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np

from analysis.draw_lock import DRAW_LOCK
from analysis.maps.stop import check_stop

# Longest side of the image drawn into a PNG (it is shown ~450 px high): larger maps are reduced
# by an integer block mean first, so that drawing costs the same at every map size.
PNG_PIXELS = 900


def _reduced(values: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(block means of the valid pixels, block holds a valid pixel) with k x k blocks, k the
    smallest integer bringing the longest side to <= PNG_PIXELS (edge remainders dropped)."""
    h, w = values.shape
    k = int(np.ceil(max(h, w) / PNG_PIXELS))
    if k <= 1:
        return values, valid
    hh, ww = (h // k) * k, (w // k) * k
    ok = valid[:hh, :ww]
    if ok.all():  # the common case: plain block means, no masking pass
        s = values[:hh, :ww].reshape(hh // k, k, ww // k, k).sum(axis=(1, 3), dtype=np.float64)
        return s / (k * k), np.ones(s.shape, dtype=bool)
    v = np.where(ok, values[:hh, :ww], 0.0).astype(np.float64)
    c = ok.reshape(hh // k, k, ww // k, k).sum(axis=(1, 3))
    s = v.reshape(hh // k, k, ww // k, k).sum(axis=(1, 3))
    return np.where(c > 0, s / np.maximum(c, 1), 0.0), c > 0


class _MapFigure:
    """One Agg figure for the map PNGs of a map (the same shape, so the same figure size, axes and
    extent): the first PNG builds it (figure, axes, image, colour bar, labels); each later one
    replaces the image's data, colour limits, title and colour-bar label and draws again. The
    same pixels as a new figure per PNG (measured on the 2 MP session's slope and n maps), without
    building the figure, its axes and its colour bar twice (~0.03 s of CPU per map)."""

    def __init__(self) -> None:
        self._parts: tuple[Any, ...] | None = None

    def png(self, path: Path, values: np.ndarray, valid: np.ndarray, label: str, title: str) -> None:
        """values drawn into the PNG at path (holding `analysis.draw_lock.DRAW_LOCK`: drawn on the
        map's thread, beside the report's angle plot)."""
        with DRAW_LOCK:
            self._draw(path, values, valid, label, title)

    def _draw(self, path: Path, values: np.ndarray, valid: np.ndarray, label: str, title: str) -> None:
        h, w = values.shape
        shown, shown_valid = _reduced(values, valid)
        data = np.ma.masked_array(shown, mask=~shown_valid)
        # colour limits from at most ~250k pixels (a strided grid): the 1st and 99th percentiles of
        # 2 MP pixels cost a gather and a partition of millions of values for a display range
        step = max(1, int(np.ceil(np.sqrt(values.size / 250_000))))
        sv, sok = values[::step, ::step], valid[::step, ::step]
        if valid.any():
            lo, hi = np.percentile(sv[sok] if sok.any() else values[valid], [1, 99])
            if hi <= lo:
                lo, hi = lo - 1e-3, hi + 1e-3
        else:
            lo, hi = 0.0, 1.0
        if self._parts is not None and self._parts[0] == (h, w):
            _, fig, ax, im, bar = self._parts
            im.set_data(data)
            im.set_clim(lo, hi)  # the colour bar follows its mappable
            ax.set_title(title, fontsize=10)
            bar.set_label(label)
        else:
            fig, ax, im, bar = _new_figure(data, lo, hi, h, w, label, title)
            self._parts = ((h, w), fig, ax, im, bar)
        _write_png(fig, path)


def _write_png(fig: Any, path: Path) -> None:
    """The figure's pixels as a PNG at path: drawn once on its Agg canvas (fixed margins, the
    figure's 100 dpi: the pixels `savefig` writes) and encoded by OpenCV at zlib level 1 without
    PNG's row filters, as `analysis.report.plots.png_uri` does for the report's plots (Pillow's
    encoder with its adaptive filters, through savefig, took ~40 ms of a map PNG's ~0.15 s)."""
    import cv2  # the channel order and PNG encoding only

    fig.canvas.draw()
    bgra = cv2.cvtColor(np.asarray(fig.canvas.buffer_rgba()), cv2.COLOR_RGBA2BGRA)
    params = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
    ok, data = cv2.imencode(".png", bgra, params)
    if not ok:
        raise OSError(f"{path}: PNG encoding failed")
    path.write_bytes(data.tobytes())


def _new_figure(
    data: np.ndarray, lo: float, hi: float, h: int, w: int, label: str, title: str
) -> tuple[Any, Any, Any, Any]:
    """(figure, axes, image, colour bar) of one map PNG: the map with its colour bar and labels."""
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    aspect = w / max(h, 1)
    fig = Figure(figsize=(min(10.0, 3.0 + 4.5 * aspect), 4.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.6")
    im = ax.imshow(data, cmap=cmap, vmin=lo, vmax=hi, interpolation="nearest", extent=(0, w, h, 0))
    ax.set_xlabel("u (sample columns)")
    ax.set_ylabel("v (sample rows)")
    ax.set_title(title, fontsize=10)
    bar = fig.colorbar(im, ax=ax)
    bar.set_label(label)
    # fixed margins (inches: room for the tick labels, axis labels and title) instead of
    # tight_layout, which draws the whole figure once more (~60 ms of CPU per map PNG)
    fw = fig.get_figwidth()
    fig.subplots_adjust(left=0.85 / fw, right=1.0 - 0.35 / fw, bottom=0.6 / 4.5, top=1.0 - 0.4 / 4.5)
    return fig, ax, im, bar


def _tif(out_dir: Path, name: str, arr: np.ndarray, meta: dict[str, Any], what: str) -> Path:
    import tifffile

    p = out_dir / name
    meta = {**meta, "quantity": what}
    tifffile.imwrite(p, np.ascontiguousarray(arr), photometric="minisblack", metadata=meta)
    return p


def _meta(model: str, block: int, angles_deg: np.ndarray) -> dict[str, Any]:
    return {"model": model, "block": block, "angles_deg": [float(a) for a in angles_deg]}


def write_value_pngs(
    model: str,
    block: int,
    slope: np.ndarray,
    n: np.ndarray | None,
    valid: np.ndarray,
    slope_stats: dict[str, Any],
    n_stats: dict[str, Any] | None,
    out_dir: Path,
    names: dict[str, str],
    stop: threading.Event | None = None,
) -> dict[str, Path]:
    """The slope and n PNGs (titles from slope_stats / n_stats: `roughness_map._stats`) into
    out_dir; returns {key: path}. They depend on nothing that the σ calibration changes, so
    `roughness_map` draws them on a thread while it calibrates the σ and writes the TIFFs.
    stop: once set, raises `analysis.maps.stop.MapStopped` before the next file."""
    check_stop(stop)
    out_dir.mkdir(parents=True, exist_ok=True)
    s = slope_stats
    med = f"median {s['median']:.3f}, IQR {s['iqr']:.3f}" if s.get("count") else "no valid pixel"
    files = {"slope_png": out_dir / names["slope_png"]}
    figure = _MapFigure()  # both PNGs on one figure
    title = f"{model}: slope map ({med}), block {block}"
    figure.png(files["slope_png"], slope, valid, "RMS slope m = σ/T", title)
    if n is not None:
        check_stop(stop)
        sn = n_stats or {}
        medn = f"median {sn['median']:.3f}" if sn.get("count") else "no valid pixel"
        files["n_png"] = out_dir / names["n_png"]
        figure.png(files["n_png"], n, valid, "refractive index n", f"{model}: n map ({medn})")
    return files


def write_value_tiffs(
    model: str,
    block: int,
    angles_deg: np.ndarray,
    slope: np.ndarray,
    n: np.ndarray | None,
    valid: np.ndarray,
    out_dir: Path,
    names: dict[str, str],
) -> dict[str, Path]:
    """The slope, valid and n TIFFs into out_dir; returns {key: path}."""
    out_dir.mkdir(parents=True, exist_ok=True)
    meta = _meta(model, block, angles_deg)
    files = {"slope": _tif(out_dir, names["slope"], slope.astype(np.float32), meta, "RMS slope m = sigma/T")}
    files["valid"] = _tif(out_dir, names["valid"], valid.astype(np.uint8), meta, "1 = fitted pixel")
    if n is not None:
        files["n"] = _tif(out_dir, names["n"], n.astype(np.float32), meta, "refractive index n")
    return files


def write_sigma_maps(
    model: str,
    block: int,
    angles_deg: np.ndarray,
    slope_sigma: np.ndarray,
    n_sigma: np.ndarray | None,
    out_dir: Path,
    names: dict[str, str],
) -> dict[str, Path]:
    """The σ TIFFs (inf: undetermined) into out_dir; returns {key: path}."""
    out_dir.mkdir(parents=True, exist_ok=True)
    meta = _meta(model, block, angles_deg)
    what = "1-sigma uncertainty of {} (inf: undetermined)"
    sm = np.asarray(slope_sigma, dtype=np.float32)
    files = {"slope_sigma": _tif(out_dir, names["slope_sigma"], sm, meta, what.format("m"))}
    if n_sigma is not None:
        sn = np.asarray(n_sigma, dtype=np.float32)
        files["n_sigma"] = _tif(out_dir, names["n_sigma"], sn, meta, what.format("n"))
    return files


# The order of a MapResult's files (report.json `map.files`).
FILE_ORDER = ("slope", "slope_sigma", "valid", "slope_png", "n", "n_sigma", "n_png", "summary")


def in_order(files: dict[str, Path]) -> dict[str, Path]:
    """files in FILE_ORDER."""
    return {k: files[k] for k in FILE_ORDER if k in files}

"""Window mean of a RAW file without demosaicing.

A window mean needs no colour interpolation: LibRaw's unpack gives the CFA data
(`raw_image_visible`, uint16, one colour per pixel), and the mean of each colour channel over the
window is

    mean_c = (1 / N_c) · Σ_{(y, x) ∈ window, colour(y, x) = c, v < sat} (v(y, x) − black_c)     [DN]

with black_c = `black_level_per_channel[c]` and the colour index of each pixel as in
`raw_colors_visible`. The normalised channel mean is mean_c / (white − black_c), in units of the
full scale (0 = black, 1 = white level). Pixels at or above the saturation level carry no
information about the radiance and are left out of the means (and counted).

Speed: only the window is ever read out of LibRaw's buffer, and no full-frame array is built.
`raw_colors_visible` materialises a full-frame uint8 array (rawpy pads `raw_pattern` over the
raw frame with mode="wrap"); the colour of visible pixel (y, x) is
`raw_pattern[(y + top_margin) % n, (x + left_margin) % n]`, which is what that array holds, so
each of the n × n phases of the window (a strided view, one colour) is summed directly. The cost
is LibRaw's unpack plus O(window) work; see `bench/bench_raw_window.py`.

Every file is validated as a whole first (`analysis.raw_validate`, strip by strip over LibRaw's
buffer, no full-frame copy): a damaged file never yields a window mean. rawpy is imported lazily
(a hardware/format library; analysis of PNG sessions never loads it).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from analysis.raw_validate import opened_raw, phase_black, validate_mosaic

Window = tuple[int, int, int, int]  # x, y, width, height in pixels of the visible image

_NAMES_RGBG = {0: "R", 1: "G", 2: "B", 3: "G2"}


@dataclass(frozen=True)
class RawWindowMean:
    """Per-channel statistics of one RAW window (channel keys are LibRaw colour indices).

    channel_dn: black-subtracted mean per colour index [DN]; channel_norm: the same in units of
    (white − black_c); counts: unsaturated pixels averaged; saturated: pixels left out per channel;
    mean: the combination Σ w_c · channel_norm_c / Σ w_c (see `raw_window_mean`);
    names: colour index → letter from LibRaw's colour description ("R", "G", "B", "G2").
    """

    path: str
    window: Window
    channel_dn: dict[int, float]
    channel_norm: dict[int, float]
    counts: dict[int, int]
    saturated: dict[int, int]
    black_level: dict[int, float]
    white_level: float
    mean: float
    names: dict[int, str] = field(default_factory=dict)

    @property
    def saturated_fraction(self) -> float:
        """Fraction of the window's pixels at or above the saturation level."""
        total = sum(self.counts.values()) + sum(self.saturated.values())
        return sum(self.saturated.values()) / total if total else 0.0


def _channel_names(color_desc: bytes, colours: list[int]) -> dict[int, str]:
    desc = color_desc.decode("ascii", "replace")
    names: dict[int, str] = {}
    for c in colours:
        letter = desc[c] if c < len(desc) else str(c)
        names[c] = "G2" if (c == 3 and letter == "G") else letter
    return names


def _check_window(path: str, window: Window | None, height: int, width: int) -> Window:
    if window is None:
        return (0, 0, width, height)
    x, y, w, h = (int(v) for v in window)
    if w <= 0 or h <= 0:
        raise ValueError(f"{path}: window {window} has no pixels")
    if x < 0 or y < 0 or x + w > width or y + h > height:
        raise ValueError(f"{path}: window {window} lies outside the {width}x{height} visible image")
    return (x, y, w, h)


def _combine(
    path: str,
    norm: Mapping[int, float],
    counts: Mapping[int, int],
    names: Mapping[int, str],
    weights: str | Mapping[str, float],
) -> float:
    if weights == "cfa":  # the plain mean of every unsaturated window pixel, normalised
        w = {c: float(counts[c]) for c in norm}
    elif weights == "equal":  # R, G, B equally; the two greens of an RGBG sensor share one weight
        greens = [c for c in norm if names.get(c, "").startswith("G")]
        w = {c: (1.0 / len(greens) if c in greens else 1.0) for c in norm}
    elif isinstance(weights, Mapping):
        w = {c: float(weights.get(names.get(c, str(c)), 0.0)) for c in norm}
    else:
        raise ValueError(f"{path}: weights must be 'cfa', 'equal' or a mapping of channel names: {weights!r}")
    total = sum(w.values())
    if total <= 0:
        raise ValueError(f"{path}: channel weights {dict(w)} sum to zero")
    return float(sum(w[c] * norm[c] for c in norm) / total)


def raw_window_mean(
    path: str | Path,
    window: Window | None = None,
    *,
    weights: str | Mapping[str, float] = "cfa",
    saturation_level: float | None = None,
) -> RawWindowMean:
    """Per-channel, black-subtracted mean of the CFA data of `path` over `window` (no demosaicing).

    window: (x, y, width, height) in pixels of the visible image (`raw_image_visible`); None = all.
    weights: "cfa" (every unsaturated pixel counts once: the plain window mean), "equal" (R, G, B
    weighted equally) or a mapping such as {"R": 0.2126, "G": 0.7152, "B": 0.0722} (keys from
    LibRaw's colour description; the second green is "G2").
    saturation_level: raw value at and above which a pixel is saturated (default: the file's white
    level). Raises ValueError naming the file when the window is outside the image or a channel
    has no unsaturated pixel, and InvalidRawError (a ValueError) when LibRaw cannot read the file or
    the mosaic fails `analysis.raw_validate.validate_mosaic` (the same check capture applies).
    """
    name = str(path)
    with opened_raw(name, name) as (raw, visible):  # LibRaw's errors -> InvalidRawError (ValueError)
        sizes = raw.sizes
        black = [float(b) for b in raw.black_level_per_channel]
        white = float(raw.white_level)
        sat = white if saturation_level is None else float(saturation_level)
        if visible.ndim == 3:
            validate_mosaic(visible, np.asarray(black[: visible.shape[2]]), white, name)
        else:
            tile = phase_black(raw.raw_pattern, black, sizes.top_margin, sizes.left_margin)
            validate_mosaic(visible, tile, white, name)  # the whole mosaic, strip by strip: no copy
        x, y, w, h = _check_window(name, window, visible.shape[0], visible.shape[1])
        win = visible[y : y + h, x : x + w]
        sums: dict[int, float] = {}
        counts: dict[int, int] = {}
        nsat: dict[int, int] = {}

        def accumulate(colour: int, part: np.ndarray[Any, Any]) -> None:
            hot = part >= sat
            n_hot = int(np.count_nonzero(hot))
            s = float(part.sum(dtype=np.float64))
            if n_hot:
                s -= float(part[hot].sum(dtype=np.float64))
            sums[colour] = sums.get(colour, 0.0) + s
            counts[colour] = counts.get(colour, 0) + part.size - n_hot
            nsat[colour] = nsat.get(colour, 0) + n_hot

        if win.ndim == 3:  # colour-plane raw (Foveon, linear DNG): one plane per channel
            for c in range(win.shape[2]):
                accumulate(c, win[:, :, c])
            colour_desc = raw.color_desc
        else:
            pattern = raw.raw_pattern
            n = pattern.shape[0]
            for dy in range(min(n, h)):
                for dx in range(min(n, w)):
                    colour = int(pattern[(y + dy + sizes.top_margin) % n, (x + dx + sizes.left_margin) % n])
                    accumulate(colour, win[dy::n, dx::n])
            colour_desc = raw.color_desc
    colours = sorted(sums)
    names = _channel_names(colour_desc, colours)
    channel_dn: dict[int, float] = {}
    channel_norm: dict[int, float] = {}
    for c in colours:
        if counts[c] == 0:
            raise ValueError(
                f"{name}: channel {names[c]} of window {(x, y, w, h)} is saturated everywhere (>= {sat:g})"
            )
        b = black[c] if c < len(black) else black[0]
        channel_dn[c] = sums[c] / counts[c] - b
        span = white - b
        if span <= 0:
            raise ValueError(f"{name}: white level {white:g} not above the black level {b:g} of {names[c]}")
        channel_norm[c] = channel_dn[c] / span
    black_used = {c: (black[c] if c < len(black) else black[0]) for c in colours}
    return RawWindowMean(
        path=name,
        window=(x, y, w, h),
        channel_dn=channel_dn,
        channel_norm=channel_norm,
        counts=counts,
        saturated=nsat,
        black_level=black_used,
        white_level=white,
        mean=_combine(name, channel_norm, counts, names, weights),
        names=names,
    )


def raw_window_reference(path: str | Path, window: Window | None = None) -> dict[int, float]:
    """Reference for tests and benchmarks: decode the whole CFA frame to float, subtract the black of
    every pixel through `raw_colors_visible`, and average each colour over the window [DN].

    Slow on purpose (full-frame arrays); no saturation handling. Not used in production paths.
    """
    import rawpy

    with rawpy.imread(str(path)) as raw:
        full = raw.raw_image_visible.astype(np.float64)
        colours = raw.raw_colors_visible.copy()
        black = np.asarray(raw.black_level_per_channel, dtype=np.float64)
    full -= black[colours]
    x, y, w, h = _check_window(str(path), window, full.shape[0], full.shape[1])
    sub, col = full[y : y + h, x : x + w], colours[y : y + h, x : x + w]
    return {int(c): float(sub[col == c].mean()) for c in np.unique(col)}

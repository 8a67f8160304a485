"""One camera frame -> the live view: linear radiance, clip fractions, histogram, window, overlay.

The signal is linearised as the analysis does (`analysis.frames.linearise_pixels`; a RAW frame's
CFA mosaic per colour with its own black level, no demosaicing), divided by exposure (s) and gain:
radiance in full-scale units per second at unit gain, the unit of report.json. The window is the
analysis' own choice for one frame (`analysis.window.choose_window`: the detected sample, eroded by
`window.margin_px`; or the configured fixed window shrunk by cos(theta)), and its radiance and
standard error come from `analysis.window.window_stats`, so the page shows the number a capture
at this angle would give for a single frame.

Saturated: codes at or above the frame's `saturation_level` (the full-well code where the camera
reports one) or else its white level. Black: codes at the ADC floor 0, or at or below the black
level for linear and RAW frames with a black level. The histogram has HIST_BINS equal bins from
0 to the white level.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

HIST_BINS = 64
MAX_DISPLAY_WIDTH = 1024
_SRGB_LUT_SIZE = 4096


@dataclass
class LiveView:
    """What the page shows of one frame: `state` (JSON-ready) and `png` (frame with overlay)."""

    state: dict[str, Any]
    png: bytes


def _srgb_lut() -> np.ndarray:
    v = np.linspace(0.0, 1.0, _SRGB_LUT_SIZE)
    enc = np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1 / 2.4) - 0.055)
    return np.round(255.0 * enc).astype(np.uint8)


_LUT = _srgb_lut()


def _raw_signal(codes: np.ndarray, meta: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, float]:
    """(signal, per-pixel black level, white) of a CFA mosaic: (v - black_c) / (white - black_c)."""
    white = float(meta.get("white_level") or np.iinfo(codes.dtype).max)
    blacks = np.asarray(meta.get("black_level") or [0.0], dtype=np.float32).ravel()
    pattern = np.asarray(meta.get("raw_pattern") or [[0]], dtype=np.intp)
    h, w = codes.shape[:2]
    reps = (-(-h // pattern.shape[0]), -(-w // pattern.shape[1]))
    colours = np.tile(pattern, reps)[:h, :w]
    black = blacks[np.minimum(colours, blacks.size - 1)]
    signal = (codes.astype(np.float32) - black) / np.maximum(np.float32(white) - black, 1.0)
    return signal, black, white


def linear_frame(pixels: np.ndarray, meta: dict[str, Any], response: str, gamma: float,
                 lut: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """(signal, saturated, black, black_level, white_level) of a frame's decoded pixels."""
    from analysis.frames import linearise_pixels

    fmt = str(meta.get("pixel_format", ""))
    if fmt == "raw":
        signal, black_img, white = _raw_signal(pixels, meta)
        black_level = float(np.mean(black_img))
        floor = pixels <= black_img
    else:
        signal, _, _ = linearise_pixels(pixels, meta, response, gamma, lut, name="live frame")
        full = float(np.iinfo(pixels.dtype).max) if np.issubdtype(pixels.dtype, np.integer) else 1.0
        white = float(meta.get("white_level") or full)
        black_level = float(meta.get("black_level") or 0.0) if fmt != "srgb8" else 0.0
        floor = pixels <= black_level if black_level > 0 else pixels <= 0
        if floor.ndim == 3:
            floor = floor.all(axis=2)
    level = float(meta.get("saturation_level") or white)
    saturated = pixels >= level
    if saturated.ndim == 3:
        saturated = saturated.any(axis=2)
    return signal, saturated, floor, black_level, white


def histogram(pixels: np.ndarray, white: float, bins: int = HIST_BINS) -> list[int]:
    """Counts of the codes in `bins` equal bins over [0, white] (everything above in the last)."""
    codes = pixels.ravel().astype(np.float64)
    idx = np.minimum((codes * (bins / max(white, 1.0))).astype(np.int64), bins - 1)
    return np.bincount(np.maximum(idx, 0), minlength=bins).tolist()


def display_image(pixels: np.ndarray, signal: np.ndarray, meta: dict[str, Any]) -> np.ndarray:
    """8-bit BGR image to show: sRGB frames as they are, linear and RAW ones sRGB-encoded."""
    if str(meta.get("pixel_format", "")) == "srgb8" and pixels.dtype == np.uint8:
        img = pixels
    else:
        idx = np.clip(signal * (_SRGB_LUT_SIZE - 1), 0, _SRGB_LUT_SIZE - 1).astype(np.intp)
        img = _LUT[idx]
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    return np.ascontiguousarray(img)


def overlay(img: np.ndarray, saturated: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Saturated pixels in red, the window's outline (2 px) in green (BGR)."""
    from scipy import ndimage

    out = img.copy()
    out[saturated] = (0, 0, 255)
    if mask.any():
        edge = mask & ~ndimage.binary_erosion(mask, iterations=2)
        out[edge] = (0, 255, 0)
    return out


def encode_png(img: np.ndarray) -> bytes:
    """PNG bytes of a BGR image, halved until it is at most MAX_DISPLAY_WIDTH wide."""
    import cv2

    while img.shape[1] > MAX_DISPLAY_WIDTH:
        img = cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 BGR image
        raise ValueError("live: the frame could not be encoded as PNG")
    return buf.tobytes()


@dataclass
class Measured:
    """A frame measured as the analysis would: `state` (JSON-ready), the linear signal, the
    saturated mask and the window (`analysis.window.Window`)."""

    state: dict[str, Any]
    signal: np.ndarray
    saturated: np.ndarray
    window: Any


def measure_frame(pixels: np.ndarray, meta: dict[str, Any], angle_deg: float, analysis: Any) -> Measured:
    """Clip fractions, histogram, window and window radiance of one frame taken at `angle_deg`
    (module docstring); `analysis` is the config's AnalysisConfig (response curve, window mode and
    margin, clip limits)."""
    from analysis.window import choose_window, fixed_window, window_stats

    signal, sat, blk, black_level, white = linear_frame(
        pixels, meta, analysis.response, analysis.gamma, analysis.response_lut
    )
    exposure_s = float(meta.get("exposure_s") or 1.0)
    gain = float(meta["gain"]) if meta.get("gain") is not None else 1.0
    # a gain of 0 is a driver's "no extra gain" (OpenCV); the analysis divides by 1 then too
    radiance = signal / np.float32(exposure_s * (gain if gain > 0 else 1.0))
    wcfg = analysis.window
    if wcfg.mode == "fixed" and wcfg.fixed is not None:
        window = fixed_window(radiance.shape, wcfg.fixed, angle_deg)
    else:
        window = choose_window(radiance, angle_deg, None, wcfg.margin_px, wcfg.min_pixels)
    stats = window_stats(
        radiance, [radiance], sat, blk, window, wcfg.min_pixels,
        analysis.saturation_fraction, analysis.black_fraction, wcfg.subwindows,
    )
    n = sat.size
    state = {
        "exposure_s": exposure_s,
        "gain": gain,
        "pixel_format": str(meta.get("pixel_format", "")),
        "width": int(pixels.shape[1]),
        "height": int(pixels.shape[0]),
        "saturated_fraction": float(np.count_nonzero(sat)) / n,
        "black_fraction": float(np.count_nonzero(blk)) / n,
        "saturation_limit": float(analysis.saturation_fraction),
        "black_limit": float(analysis.black_fraction),
        "black_level": black_level,
        "white_level": white,
        "min_code": float(pixels.min()),
        "max_code": float(pixels.max()),
        "histogram": {"counts": histogram(pixels, white), "max_code": white},
        "window": {
            "source": window.source,
            "bbox": list(window.bbox),
            "pixels": window.pixels,
            "note": window.note,
        },
        "radiance": {
            "mean": stats.mean,
            "stderr": stats.stderr,
            "valid": stats.valid,
            "reason": stats.reason,
            "saturated_fraction": stats.saturated_fraction,
            "black_fraction": stats.black_fraction,
            "unit": "full-scale units / s at unit gain",
        },
    }
    return Measured(state, signal, sat, window)


def analyse_frame(pixels: np.ndarray, meta: dict[str, Any], angle_deg: float, analysis: Any) -> LiveView:
    """`measure_frame` plus the overlay PNG the page shows."""
    m = measure_frame(pixels, meta, angle_deg, analysis)
    png = encode_png(overlay(display_image(pixels, m.signal, meta), m.saturated, m.window.mask))
    return LiveView(m.state, png)

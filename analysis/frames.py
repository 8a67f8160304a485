"""Frames on disk -> linear radiance images.

A frame file is decoded to *linear signal* in units of the sensor's full scale,
    s = (v - black) / (white - black)                     (per CFA channel for RAW)
and divided by exposure time (s) and gain (linear) to give a radiance in full-scale units per
second, R = s / (t_exp * gain). RAW files are read as CFA values with rawpy (no demosaicing: a
window mean needs none). 8-bit gamma frames ("srgb8") are linearised with the sRGB curve
(IEC 61966-2-1), a power law or a lookup table; where the frame states its sensor's DN lattice
(meta sensor_black_level / sensor_white_level) an assumed curve is inverted mean-preservingly
(analysis/radiometry/assumed.py, eqs. A1-A2). Colour frames are averaged over channels.

Besides the signal, every decoded frame carries two masks: `saturated` (code at or above the
white level: clipped high) and `black` (code at the ADC floor 0: clipped low). Both bias a mean,
so the window statistics count them.

`FrameRecord` is the plain record analysis takes (the CLI converts the session reader's
records); analysis never imports acquisition.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from analysis.radiometry.assumed import forward_curve, lattice_means, sensor_lattice
from analysis.raw_validate import InvalidRawError, is_raw_suffix, opened_raw, phase_black, validate_mosaic


@dataclass(frozen=True)
class FrameRecord:
    """One frame of a session, as plain data.

    angle_deg: commanded angle (deg); measured_deg: read-back angle (deg) or None;
    kind: "light" | "dark" | "reference"; sweep: "forward" | "return"; t_start/t_end in seconds
    of the session clock; meta: the camera's metadata (pixel_format, black_level, white_level).
    """

    path: Path
    angle_deg: float
    measured_deg: float | None = None
    kind: str = "light"
    sweep: str = "forward"
    repeat: int = 0
    step: int = 0
    exposure_s: float = 1.0
    gain: float = 1.0
    t_start: float | None = None
    t_end: float | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def angle(self) -> float:
        """Best known angle (deg): the measured one when recorded, else the commanded one."""
        return float(self.measured_deg) if self.measured_deg is not None else float(self.angle_deg)

    @property
    def t_mid(self) -> float | None:
        """Mid-exposure time (s), or None when the session recorded no times."""
        if self.t_start is None:
            return None
        return 0.5 * (self.t_start + (self.t_end if self.t_end is not None else self.t_start))

    @classmethod
    def from_mapping(cls, rec: Mapping[str, Any], root: Path | str | None = None) -> FrameRecord:
        """Build from a manifest-like dict; `file`/`path` is resolved against `root`."""
        raw_path = rec.get("path", rec.get("file"))
        if raw_path is None:
            raise ValueError(f"frame record of step {rec.get('step')}: no 'path' or 'file'")
        path = Path(raw_path)
        if root is not None and not path.is_absolute():
            path = Path(root) / path
        meta = dict(rec.get("meta") or {})
        return cls(
            path=path,
            angle_deg=float(rec["angle_deg"]),
            measured_deg=None if rec.get("measured_deg") is None else float(rec["measured_deg"]),
            kind=str(rec.get("kind", "light")),
            sweep=str(rec.get("sweep", "forward")),
            repeat=int(rec.get("repeat", 0) or 0),
            step=int(rec.get("step", 0) or 0),
            exposure_s=float(rec.get("exposure_s", meta.get("exposure_s", 1.0)) or 1.0),
            gain=float(rec.get("gain", meta.get("gain", 1.0)) or 1.0),
            t_start=None if rec.get("t_start") is None else float(rec["t_start"]),
            t_end=None if rec.get("t_end") is None else float(rec["t_end"]),
            meta=meta,
        )


@dataclass
class LinearFrame:
    """A decoded frame: `signal` in full-scale units (float32, H x W), clip masks, and the
    exposure (s) and gain that `radiance` divides out."""

    signal: np.ndarray
    saturated: np.ndarray
    black: np.ndarray
    exposure_s: float = 1.0
    gain: float = 1.0
    cfa: np.ndarray | None = None
    origin: tuple[int, int] = (0, 0)  # (x, y) of signal[0, 0] in the file's frame (a box read)
    full_shape: tuple[int, ...] | None = None  # the file's frame shape when only a box was read

    @property
    def radiance(self) -> np.ndarray:
        """signal / (exposure_s * gain): full-scale units per second at unit gain."""
        return self.signal / np.float32(self.exposure_s * self.gain)


def srgb_to_linear(v: np.ndarray) -> np.ndarray:
    """sRGB electro-optical transfer (IEC 61966-2-1) for values in [0, 1]:
    v / 12.92 for v <= 0.04045, else ((v + 0.055) / 1.055) ** 2.4."""
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((np.maximum(v, 0.04045) + 0.055) / 1.055) ** 2.4)


def response_lut(response: str, gamma: float = 2.2, lut: Sequence[float] | None = None) -> np.ndarray:
    """256-entry table code -> linear value in [0, 1] for 8-bit gamma frames; "file:PATH" reads a
    response file (256 x C for a colour camera, one column per channel, in OpenCV's BGR order)."""
    codes = np.arange(256, dtype=np.float64) / 255.0
    if response == "srgb":
        return srgb_to_linear(codes)
    if response == "linear":
        return codes
    if response == "gamma":
        return codes**gamma
    if response.startswith("file:"):  # a recovered response (analysis.radiometry.response)
        from analysis.radiometry.files import file_path
        from analysis.radiometry.response import read_response, table

        curve, _ = read_response(file_path(response, "analysis.response"))
        t = table(curve).astype(np.float64)
        return t[:, 0] if t.shape[1] == 1 else t
    if response == "lut":
        if lut is None or len(lut) != 256:
            raise ValueError("response 'lut' needs a 256-entry response_lut")
        table = np.asarray(lut, dtype=np.float64)
        if not np.all(np.isfinite(table)) or np.any(np.diff(table) < 0):
            raise ValueError("response_lut must be finite and non-decreasing")
        return table
    raise ValueError(f"unknown response {response!r}; expected srgb, linear, gamma or lut")


@functools.lru_cache(maxsize=16)
def _lattice_table(response: str, gamma: float, black: int, white: int) -> np.ndarray:
    """Eqs. A1-A2 (analysis.radiometry.assumed) for an assumed curve on a stated sensor lattice."""
    encode = forward_curve(response, gamma)
    if encode is None:
        raise ValueError(f"response {response!r} states no forward curve for the sensor lattice")
    table = lattice_means(encode, black, white, response_lut(response, gamma))
    table = table.astype(np.float32)
    table.flags.writeable = False
    return table


def read_pixels(path: Path) -> np.ndarray:
    """Decode a PNG/TIFF (any depth, grey or colour) with OpenCV, unchanged (uint8/uint16)."""
    import cv2  # lazy: analysis of RAW sessions does not need OpenCV

    # a damaged file is reported by us, in one line; silence OpenCV's own stderr logging of it
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)

    if not Path(path).exists():
        raise OSError(f"{path}: no such frame file")
    data = np.fromfile(str(path), dtype=np.uint8)
    try:
        img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:  # e.g. a header declaring more than CV_IO_MAX_IMAGE_PIXELS
        reason = getattr(exc, "err", None) or str(exc).strip().splitlines()[-1]
        raise ValueError(f"{path}: not a decodable image ({reason})") from None
    if img is None:
        raise ValueError(f"{path}: not a decodable image")
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    return img


def _levels(meta: Mapping[str, Any], dtype: np.dtype) -> tuple[float, float]:
    full = float(np.iinfo(dtype).max) if np.issubdtype(dtype, np.integer) else 1.0
    black = float(meta.get("black_level", 0.0) or 0.0)
    white = float(meta.get("white_level", full) or full)
    return black, white


def linearise_pixels(
    pixels: np.ndarray,
    meta: Mapping[str, Any],
    response: str = "srgb",
    gamma: float = 2.2,
    lut: Sequence[float] | None = None,
    name: str = "frame",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(signal, saturated, black) for decoded PNG/TIFF pixels according to meta["pixel_format"].

    srgb8: the 8-bit codes through the response table; encoded16: 16-bit tone-mapped codes through
    the same table, interpolated; linear8/linear16: (v - black)/(white - black). Saturated: at or
    above the file's white level, or the camera's `saturation_level` (meta) when that is lower (the
    sensor's full well below the ADC's range). Colour pixels are linearised per channel and
    averaged; a pixel is saturated when any
    channel is clipped, black when every channel sits at the floor.
    """
    fmt = str(meta.get("pixel_format", "srgb8" if pixels.dtype == np.uint8 else "linear16"))
    if fmt == "srgb8":
        if pixels.dtype != np.uint8:
            raise ValueError(f"{name}: pixel_format srgb8 needs 8-bit pixels, got {pixels.dtype}")
        lattice = sensor_lattice(meta) if response in ("srgb", "gamma", "linear") else None
        if lattice is not None:  # the sensor's DN lattice is stated: eqs. A1-A2
            table = _lattice_table(response, gamma, *lattice)
        else:
            table = response_lut(response, gamma, lut).astype(np.float32)
        if table.ndim == 2 and pixels.ndim == 3 and pixels.shape[2] == table.shape[1]:
            lin = table[pixels, np.arange(table.shape[1])]  # one curve per channel
        else:
            lin = (table if table.ndim == 1 else table.mean(axis=1))[pixels]
        sat, blk = clip_masks(pixels, saturation_code(meta, 255.0))
    elif fmt == "encoded16":  # 16-bit tone-mapped: the 256-entry response, interpolated
        if pixels.dtype != np.uint16:
            raise ValueError(f"{name}: pixel_format encoded16 needs 16-bit pixels, got {pixels.dtype}")
        table = response_lut(response, gamma, lut)
        table = table if table.ndim == 1 else table.mean(axis=1)
        fine = np.interp(np.arange(65536) * (255.0 / 65535.0), np.arange(256), table).astype(np.float32)
        lin = fine[pixels]
        sat, blk = clip_masks(pixels, 65535.0)
    elif fmt in ("linear8", "linear16"):
        black, white = _levels(meta, pixels.dtype)
        if white <= black:
            raise ValueError(f"{name}: white_level {white} must exceed black_level {black}")
        lin = (pixels.astype(np.float32) - np.float32(black)) / np.float32(white - black)
        sat, blk = clip_masks(pixels, saturation_code(meta, white))
    else:
        raise ValueError(f"{name}: unsupported pixel_format {fmt!r} for a PNG/TIFF frame")
    if lin.ndim == 3:
        lin = lin.mean(axis=2, dtype=np.float32)
    return np.ascontiguousarray(lin, dtype=np.float32), sat, blk


def saturation_code(meta: Mapping[str, Any], white: float) -> float:
    """The code at and above which a pixel is saturated: the file's white level `white` (codes), or
    the camera's `saturation_level` (meta) when that is lower: a sensor can clip below the ADC's
    range (full well)."""
    return min(white, float(meta.get("saturation_level") or white))


def clip_masks(pixels: np.ndarray, clip: float) -> tuple[np.ndarray, np.ndarray]:
    """(saturated, black) masks of decoded pixels (H x W or H x W x C codes): saturated where any
    channel is at or above the code `clip`, black where every channel sits at code 0."""
    sat = pixels >= clip
    blk = pixels <= 0
    if pixels.ndim == 3:
        return sat.any(axis=2), blk.all(axis=2)
    return sat, blk


def _validated(raw: Any, visible: np.ndarray, name: str) -> tuple[float, np.ndarray]:
    """(white level, per-phase black tile) of an open LibRaw file whose visible mosaic passed
    `validate_mosaic` (InvalidRawError naming the file otherwise)."""
    if visible.ndim != 2:
        raise InvalidRawError(f"{name}: not a colour-filter-array raw (shape {visible.shape})")
    white = float(raw.white_level)
    sizes = raw.sizes
    tile = phase_black(raw.raw_pattern, raw.black_level_per_channel, sizes.top_margin, sizes.left_margin)
    validate_mosaic(visible, tile, white, name)
    return white, tile


def read_raw_cfa(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """RAW file -> (signal, saturated, black, colors, cfa) as linear CFA values, no demosaicing.

    signal = (v - black_c) / (white - black_c) with the per-channel black level of the CFA
    colour c of each pixel (`raw_colors_visible`), `white_level` from the file. Also returns
    the raw codes (uint16). Every decode passes `analysis.raw_validate.validate_mosaic` (the check
    capture applies too); a file LibRaw cannot read or a damaged mosaic raises InvalidRawError
    (a ValueError) naming the file and the reason."""
    name = str(path)
    with opened_raw(path, name) as (raw, visible):
        white, tile = _validated(raw, visible, name)
        codes = np.array(visible, dtype=np.uint16, copy=True)
        colors = np.array(raw.raw_colors_visible, dtype=np.uint8, copy=True)
    signal = _linearise(codes, tile, white)
    return signal, codes >= white, codes <= 0, colors, codes


def _linearise(codes: np.ndarray, tile: np.ndarray, white: float) -> np.ndarray:
    """(v - black_c) / (white - black_c) as float32, in place, one CFA phase at a time (no
    full-frame black map); tile[dy, dx] is the black of the pixels (dy::n, dx::n) of `codes`."""
    n = tile.shape[0]
    if np.all(tile == tile.flat[0]):  # one black level: two passes (subtract into float32, scale)
        signal = np.subtract(codes, np.float32(tile.flat[0]), dtype=np.float32)
        signal *= np.float32(1.0 / (white - float(tile.flat[0])))
        return signal
    signal = codes.astype(np.float32)
    for dy in range(n):
        for dx in range(n):
            part = signal[dy::n, dx::n]
            part -= np.float32(tile[dy, dx])
            part *= np.float32(1.0 / (white - float(tile[dy, dx])))
    return signal


Box = tuple[int, int, int, int]  # x0, y0, x1, y1 (exclusive) in pixels of the frame


def _clip_box(box: Box, shape: tuple[int, ...]) -> Box:
    h, w = shape[:2]
    x0, y0 = min(max(int(box[0]), 0), w), min(max(int(box[1]), 0), h)
    return x0, y0, min(max(int(box[2]), x0), w), min(max(int(box[3]), y0), h)


def read_raw_box(path: Path, box: Box) -> LinearFrame:
    """The window-only RAW read: the whole mosaic is validated (`validate_mosaic`, strip-wise, on
    LibRaw's buffer), but only `box` is copied and linearised, as in `read_raw_cfa` (no full-frame
    array: the cost is LibRaw's unpack plus the validation plus O(box))."""
    name = str(path)
    with opened_raw(path, name) as (raw, visible):
        white, tile = _validated(raw, visible, name)
        x0, y0, x1, y1 = _clip_box(box, visible.shape)
        codes = np.array(visible[y0:y1, x0:x1], dtype=np.uint16, copy=True)
        full = tuple(visible.shape)
    n = tile.shape[0]
    shifted = tile[(np.arange(n)[:, None] + y0) % n, (np.arange(n)[None, :] + x0) % n]  # the box's phases
    signal = _linearise(codes, shifted, white)
    return LinearFrame(signal, codes >= white, codes <= 0, origin=(x0, y0), full_shape=full)


def load_frame(
    record: FrameRecord,
    response: str = "srgb",
    gamma: float = 2.2,
    lut: Sequence[float] | None = None,
) -> LinearFrame:
    """Decode one frame file to a LinearFrame (signal in full-scale units, clip masks)."""
    path = Path(record.path)
    if not path.exists():
        raise OSError(f"{path}: frame file missing (step {record.step}, {record.angle_deg} deg)")
    fmt = str(record.meta.get("pixel_format", ""))
    if fmt == "raw" or is_raw_suffix(path.suffix):
        signal, sat, blk, cfa, _ = read_raw_cfa(path)
        return LinearFrame(signal, sat, blk, record.exposure_s, record.gain, cfa)
    pixels = read_pixels(path)
    signal, sat, blk = linearise_pixels(pixels, record.meta, response, gamma, lut, name=str(path))
    if record.exposure_s <= 0 or record.gain <= 0:
        raise ValueError(f"{path}: exposure_s and gain must be positive")
    return LinearFrame(signal, sat, blk, record.exposure_s, record.gain)


class FrameError(ValueError):
    """One frame that cannot be used (unreadable, damaged, wrong shape): the message names the file
    and the angle; `record` is the frame. The pipeline excludes that frame, not the session."""

    def __init__(self, record: FrameRecord, reason: str) -> None:
        path = Path(record.path)
        for prefix in (f"{path}: ", f"{path.name}: "):
            if reason.startswith(prefix):
                reason = reason[len(prefix) :]
        super().__init__(f"{path.name} ({record.kind}, {record.angle_deg:g} deg): {reason}")
        self.record = record
        self.reason = reason


def load_frame_checked(
    record: FrameRecord,
    response: str = "srgb",
    gamma: float = 2.2,
    lut: Sequence[float] | None = None,
    shape: tuple[int, ...] | None = None,
    box: Box | None = None,
) -> LinearFrame:
    """`load_frame`, with every decode failure (and a frame whose shape differs from `shape`, the
    session's) raised as FrameError naming the file and the angle.

    box: only this part of the frame is needed (a fixed window): a RAW file is read window-only
    (`read_raw_box`), another frame is decoded and cut; `origin` and `full_shape` say where it lies."""
    try:
        path = Path(record.path)
        raw = str(record.meta.get("pixel_format", "")) == "raw" or is_raw_suffix(path.suffix)
        if box is not None and raw and path.exists():
            frame = read_raw_box(path, box)
            frame.exposure_s, frame.gain = record.exposure_s, record.gain
        else:
            frame = load_frame(record, response, gamma, lut)
            if box is not None:
                x0, y0, x1, y1 = _clip_box(box, frame.signal.shape)
                cut = (slice(y0, y1), slice(x0, x1))  # copies: the full-frame arrays are freed
                parts = (frame.signal[cut].copy(), frame.saturated[cut].copy(), frame.black[cut].copy())
                full = tuple(frame.signal.shape)
                frame = LinearFrame(*parts, frame.exposure_s, frame.gain, None, (x0, y0), full)
    except (ValueError, OSError) as exc:
        raise FrameError(record, str(exc)) from None
    check_shape(record, frame, shape)
    return frame


def check_shape(record: FrameRecord, frame: LinearFrame, shape: tuple[int, ...] | None) -> None:
    """FrameError naming the file and the angle when `frame` (its file's full frame when only a box
    was read) differs in shape from `shape`, the session's (None: any shape)."""
    full = frame.full_shape or frame.signal.shape
    if shape is not None and tuple(full) != tuple(shape):
        raise FrameError(record, f"shape {tuple(full)} differs from the session's {tuple(shape)}")


@dataclass
class AveragedFrame:
    """Frames of one angle averaged: mean radiance image, per-frame radiance images (for the
    between-frame spread) and the union of the clip masks."""

    radiance: np.ndarray
    frames: list[np.ndarray]
    saturated: np.ndarray
    black: np.ndarray


def average_frames(frames: Sequence[LinearFrame], dark_rate: np.ndarray | None = None) -> AveragedFrame:
    """Mean of the frames' radiance images (exposure and gain divided out), minus the dark rate.

    The dark rate (dark signal per second at unit gain, `dark_rate_image`) assumes the residual
    dark signal after black-level subtraction grows with exposure (dark current, stray light)."""
    if not frames:
        raise ValueError("average_frames: no frames")
    shape = frames[0].signal.shape
    rads = []
    for f in frames:
        if f.signal.shape != shape:
            raise ValueError(f"frames of one angle differ in shape: {f.signal.shape} vs {shape}")
        r = f.radiance
        if dark_rate is not None:
            if dark_rate.shape != shape:
                raise ValueError(f"dark frame shape {dark_rate.shape} differs from frame shape {shape}")
            r = r - dark_rate
        rads.append(r.astype(np.float32, copy=False))
    if len(frames) == 1:  # the frame's own masks (the union of one; no stacked copy)
        return AveragedFrame(rads[0], rads, frames[0].saturated, frames[0].black)
    mean = np.mean(np.stack(rads), axis=0, dtype=np.float32)
    sat = np.logical_or.reduce([f.saturated for f in frames])
    blk = np.logical_or.reduce([f.black for f in frames])
    return AveragedFrame(mean, rads, sat, blk)


def dark_rate_image(darks: Sequence[LinearFrame]) -> np.ndarray:
    """Dark signal per second at unit gain (full-scale units / s): the mean rate of the dark
    frames taken at the longest exposure x gain (all of them when they share one). Of a bracket of
    darks the longest shows the dark signal best (it grows with the exposure, read noise does
    not), and a camera that clips at its black level biases the short ones upwards (an 8-bit
    webcam: +1 e- per frame at 0.03 s, where the dark signal is 0.15 e-)."""
    if not darks:
        raise ValueError("dark_rate_image: no dark frames")
    return np.mean(np.stack([d.radiance for d in longest_darks(darks)]), axis=0, dtype=np.float32)


def longest_darks(darks: Sequence[LinearFrame]) -> list[LinearFrame]:
    """The dark frames at the longest exposure x gain (all of them when they share one): those
    `dark_rate_image` averages."""
    longest = max(float(d.exposure_s) * float(d.gain) for d in darks) * (1 - 1e-9)
    return [d for d in darks if float(d.exposure_s) * float(d.gain) >= longest]

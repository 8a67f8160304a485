"""HDR merge of a bracketed visit: the frames of one stage visit taken at several exposures.

Every frame k is linearised (the calibrated response), flat-corrected and divided by its exposure
t_k and gain G_k, giving a radiance estimate R_k(x, y) of the same scene. Per pixel they are
combined with the weights of a shot-noise-limited estimate (var R_k ~ R / (t_k G_k)):

    R(x, y) = sum_k w_k R_k / sum_k w_k,   w_k = t_k G_k [frame k selected at (x, y)]      (H1)

Selection. Leaving out the pixels a frame itself shows clipped (its code 0 or 255) biases the
rest: near the floor the frames that happened to read above it are kept, near saturation those
that happened to read below it (+2.4 % at 75 deg of the sim-webcam bracket, seed 5). So a frame is selected
by the level the pixel is predicted to have in it, from a first merge R^(1) by eq. H1 with the
clipped-pixel rule:

    selected_k = MERGE_FLOOR * C <= R^(1) t_k G_k <= MERGE_CEILING * C                          (H2)

with C the clip level of the frames' signal: the linear value of the camera's saturation code
(`clip_signal`: the response at code 255 or the camera's `saturation_level`, (white - black)
scaled for linear formats); when unknown (RAW), each frame's smallest saturated signal, or its
largest signal when none saturated. The flat field raises a pixel's clip to C / F >= C, so C is
the conservative choice. A pixel that no frame selects keeps R^(1). A pixel that no frame measures
at all takes the shortest exposure's value when it is saturated there (flagged saturated) and the
longest's otherwise (flagged black), so the window statistics count it as clipped. A visit of F
brackets (frames_per_angle F, repeats k n .. k n + n - 1 forming the k-th bracket of n exposures)
gives F merged images; their mean is the visit's radiance and their spread the frame term of the
window's standard error (analysis.window), which therefore stays a valid standard error of the
merged mean.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from analysis.frames import AveragedFrame, response_lut, saturation_code

MERGE_FLOOR = 0.01  # of the clip level: about 12 sigma of read noise above the floor (eq. H2)
MERGE_CEILING = 0.9  # of the clip level: the flat field and noise keep it clear of saturation


def _scale(frame: Any) -> float:
    return round(float(frame.exposure_s) * float(frame.gain), 12)


def is_bracketed(frames: Sequence[Any]) -> bool:
    """True when the frames of a visit were taken at more than one exposure x gain."""
    return len({_scale(f) for f in frames}) > 1


def brackets(frames: Sequence[Any]) -> list[list[Any]]:
    """The visit's frames (in repeat order) split into brackets of n distinct exposures; one
    bracket holding every frame when they do not split evenly."""
    n = len({_scale(f) for f in frames})
    if n <= 1 or len(frames) % n:
        return [list(frames)]
    groups = [list(frames[i : i + n]) for i in range(0, len(frames), n)]
    if any(len({_scale(f) for f in g}) != n for g in groups):
        return [list(frames)]
    return groups


def clip_signal(
    meta: Mapping[str, Any], response: str, gamma: float = 2.2, lut: Sequence[float] | None = None
) -> float | None:
    """C of eq. H2: the linear signal (full-scale units of analysis.frames) at which a frame of
    this camera clips; None for formats whose clip is not known from the metadata (RAW)."""
    fmt = str(meta.get("pixel_format", ""))
    if fmt in ("srgb8", "encoded16"):
        table = response_lut(response, gamma, lut)
        table = table if table.ndim == 1 else table.mean(axis=1)
        code = 255 if fmt == "encoded16" else int(saturation_code(meta, 255.0))
        return float(table[code])
    if fmt in ("linear8", "linear16"):
        full = 255.0 if fmt == "linear8" else 65535.0
        black = float(meta.get("black_level", 0.0) or 0.0)
        white = float(meta.get("white_level", full) or full)
        clip = saturation_code(meta, white)
        return (clip - black) / (white - black) if white > black else None
    return None


def _clip_level(frame: Any, clip: float | None) -> float:
    """C of eq. H2: `clip` when known, else the smallest signal of the frame's saturated pixels
    (its largest when none saturated)."""
    if clip is not None:
        return clip
    sig = frame.signal
    if frame.saturated.any():
        return float(np.min(sig[frame.saturated]))
    return float(np.max(sig)) if sig.size else 0.0


def merge_bracket(
    frames: Sequence[Any], dark_rate: np.ndarray | None = None, clip: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(radiance, saturated, black) of one bracket by eqs. H1-H2 (LinearFrames of one shape)."""
    shape = frames[0].signal.shape
    order = sorted(frames, key=_scale)
    rads = []
    for f in order:
        if f.signal.shape != shape:
            raise ValueError(f"frames of one bracket differ in shape: {f.signal.shape} vs {shape}")
        r = f.radiance.astype(np.float64)
        if dark_rate is not None:
            if dark_rate.shape != shape:
                raise ValueError(f"dark frame shape {dark_rate.shape} differs from frame shape {shape}")
            r = r - dark_rate
        rads.append(r)
    num = np.zeros(shape, dtype=np.float64)
    den = np.zeros(shape, dtype=np.float64)
    for f, r in zip(order, rads, strict=True):  # first merge: the frames' own clip masks
        w = np.where(~(f.saturated | f.black), _scale(f), 0.0)
        num += w * r
        den += w
    none = den <= 0.0
    first = np.divide(num, den, out=np.zeros(shape), where=~none)
    num[:] = 0.0
    den[:] = 0.0
    for f, r in zip(order, rads, strict=True):  # eq. H2: selected by the predicted level
        c = _clip_level(f, clip)
        level = first * _scale(f)
        pick = (level >= MERGE_FLOOR * c) & (level <= MERGE_CEILING * c) & ~(f.saturated | f.black)
        w = np.where(pick, _scale(f), 0.0)
        num += w * r
        den += w
    merged = np.where(den > 0.0, np.divide(num, den, out=np.zeros(shape), where=den > 0.0), first)
    sat = none & order[0].saturated
    blk = none & ~sat
    merged[sat] = rads[0][sat]
    merged[blk] = rads[-1][blk]
    return merged.astype(np.float32), sat, blk


def merge_visit(
    frames: Sequence[Any], dark_rate: np.ndarray | None = None, clip: float | None = None
) -> AveragedFrame:
    """The AveragedFrame of a bracketed visit: mean of its merged brackets (module docstring);
    clip: C of eq. H2 (`clip_signal`), None to take it from each frame."""
    if not frames:
        raise ValueError("merge_visit: no frames")
    parts = [merge_bracket(g, dark_rate, clip) for g in brackets(frames)]
    images = [p[0] for p in parts]
    mean = images[0] if len(images) == 1 else np.mean(np.stack(images), axis=0, dtype=np.float32)
    sat = np.logical_or.reduce([p[1] for p in parts])
    blk = np.logical_or.reduce([p[2] for p in parts])
    return AveragedFrame(mean, images, sat, blk)

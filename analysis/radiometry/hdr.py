"""HDR merge of a bracketed visit: the frames of one stage visit taken at several exposures.

Every frame k is linearised (the calibrated response), flat-corrected and divided by its exposure
t_k and gain G_k, giving a radiance estimate R_k(x, y) of the same scene. Per pixel they are
combined with the weights of a shot-noise-limited estimate (var R_k ~ R / (t_k G_k)), pixels that
are saturated or at the sensor floor in frame k left out:

    R(x, y) = sum_k w_k R_k / sum_k w_k,   w_k = t_k G_k [not saturated_k and not black_k]     (H1)

A pixel that no frame measures takes the shortest exposure's value when it is saturated there
(flagged saturated) and the longest's otherwise (flagged black), so the window statistics count
it as clipped. A visit of F brackets (frames_per_angle F, repeats k n .. k n + n - 1 forming the
k-th bracket of n exposures) gives F merged images; their mean is the visit's radiance and their
spread the frame term of the window's standard error (analysis.window), which therefore stays
a valid standard error of the merged mean.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from analysis.frames import AveragedFrame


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


def merge_bracket(
    frames: Sequence[Any], dark_rate: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(radiance, saturated, black) of one bracket by eq. H1 (LinearFrames of one shape)."""
    shape = frames[0].signal.shape
    num = np.zeros(shape, dtype=np.float64)
    den = np.zeros(shape, dtype=np.float64)
    any_sat = np.zeros(shape, dtype=bool)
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
        ok = ~(f.saturated | f.black)
        w = np.where(ok, _scale(f), 0.0)
        num += w * r
        den += w
        any_sat |= f.saturated
    none = den <= 0.0
    merged = np.divide(num, den, out=np.zeros(shape), where=~none)
    sat = none & order[0].saturated
    blk = none & ~sat
    merged[sat] = rads[0][sat]
    merged[blk] = rads[-1][blk]
    return merged.astype(np.float32), sat, blk


def merge_visit(frames: Sequence[Any], dark_rate: np.ndarray | None = None) -> AveragedFrame:
    """The AveragedFrame of a bracketed visit: mean of its merged brackets (module docstring)."""
    if not frames:
        raise ValueError("merge_visit: no frames")
    parts = [merge_bracket(g, dark_rate) for g in brackets(frames)]
    images = [p[0] for p in parts]
    mean = images[0] if len(images) == 1 else np.mean(np.stack(images), axis=0, dtype=np.float32)
    sat = np.logical_or.reduce([p[1] for p in parts])
    blk = np.logical_or.reduce([p[2] for p in parts])
    return AveragedFrame(mean, images, sat, blk)

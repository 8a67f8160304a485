"""Flat-field correction: the camera's relative sensitivity per pixel (vignetting, PRNU, dust).

A flat field is recorded from N frames of a uniform target (or the light alone on a diffuser),
each linearised (with the response in use) and divided by its exposure and gain, averaged, and
normalised to 1 over the central CENTRE_FRACTION x CENTRE_FRACTION of the frame:

    F(x, y) = mean_k R_k(x, y) / mean_centre(mean_k R_k)                                   (F1)
    u_F(x, y) = sd_k R_k(x, y) / sqrt(N) / mean_centre(...)     (per-pixel standard error)

The correction divides every frame's signal by F (`apply_flat`), so a window's radiance is
multiplied by 1 / F averaged over the window; the report shows the window mean of F at each
angle (`window_correction`), the factor by which the flat changed that angle.

File (`write_flat` / `read_flat`): NPZ with `flat`, `stderr` (float32 H x W), and a JSON string
`meta` (format FLAT_FORMAT, frames, exposures, camera identity, response used).
"""

from __future__ import annotations

import dataclasses
import functools
import io
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from analysis.radiometry.files import sha256_of, write_new

FLAT_FORMAT = "goniorig-flat/1"
CENTRE_FRACTION = 0.1
MIN_FLAT = 1e-3  # a flat below this (relative) marks a dead or unlit pixel


@dataclass
class FlatField:
    """A normalised flat field (eq. F1) and its per-pixel standard error."""

    flat: np.ndarray
    stderr: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) in pixels."""
        return (int(self.flat.shape[0]), int(self.flat.shape[1]))


def _centre(shape: tuple[int, ...]) -> tuple[slice, slice]:
    h, w = shape[:2]
    dh, dw = max(1, int(round(h * CENTRE_FRACTION / 2))), max(1, int(round(w * CENTRE_FRACTION / 2)))
    return slice(h // 2 - dh, h // 2 + dh), slice(w // 2 - dw, w // 2 + dw)


def make_flat(radiances: Sequence[np.ndarray], meta: Mapping[str, Any] | None = None) -> FlatField:
    """Eq. F1 from N >= 2 radiance images (signal / (exposure gain), dark subtracted)."""
    if len(radiances) < 2:
        raise ValueError(f"flat field: need at least 2 frames (got {len(radiances)})")
    stack = np.stack([np.asarray(r, dtype=np.float64) for r in radiances])
    if stack.ndim != 3:
        raise ValueError(f"flat field: frames must be 2-D images (got shape {stack.shape[1:]})")
    mean = stack.mean(axis=0)
    sd = stack.std(axis=0, ddof=1) / np.sqrt(stack.shape[0])
    ref = float(mean[_centre(mean.shape)].mean())
    if not np.isfinite(ref) or ref <= 0:
        raise ValueError(
            "flat field: the centre of the frame is dark; is the uniform target lit and in view?"
        )
    flat = mean / ref
    low = float(np.mean(flat < MIN_FLAT))
    if low > 0.01:
        raise ValueError(
            f"flat field: {100 * low:.1f} % of the pixels are dark (below {MIN_FLAT} of the centre)"
        )
    return FlatField(flat.astype(np.float32), (sd / ref).astype(np.float32), dict(meta or {}))


def write_flat(path: Path, flat: FlatField) -> str:
    """Write the flat-field NPZ (never overwrites); returns its SHA-256."""
    buf = io.BytesIO()
    meta = {"format": FLAT_FORMAT, **flat.meta}
    np.savez_compressed(
        buf, flat=flat.flat, stderr=flat.stderr, meta=np.array(json.dumps(meta, allow_nan=False))
    )
    write_new(Path(path), buf.getvalue())
    return sha256_of(Path(path))


def read_flat(path: Path) -> tuple[FlatField, str]:
    """(flat, sha256) of a flat-field file; ValueError (bad input) when missing or malformed."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: flat-field file not found")
    return _read_cached(str(path.resolve()), path.stat().st_mtime_ns, path.stat().st_size)


@functools.lru_cache(maxsize=4)
def _read_cached(path: str, mtime_ns: int, size: int) -> tuple[FlatField, str]:
    try:
        with np.load(path, allow_pickle=False) as npz:
            flat = np.asarray(npz["flat"], dtype=np.float32)
            stderr = np.asarray(npz["stderr"], dtype=np.float32)
            meta = json.loads(str(npz["meta"]))
    except (OSError, KeyError, ValueError) as exc:
        raise ValueError(f"{path}: not a flat-field file ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FLAT_FORMAT:
        raise ValueError(f"{path}: not a flat-field file (format must be {FLAT_FORMAT!r})")
    if flat.ndim != 2 or flat.shape != stderr.shape:
        raise ValueError(f"{path}: flat and stderr must be 2-D arrays of one shape")
    if not (np.all(np.isfinite(flat)) and np.all(np.isfinite(stderr))) or float(flat.min()) < MIN_FLAT:
        raise ValueError(f"{path}: flat must be finite and at least {MIN_FLAT} everywhere")
    return FlatField(flat, stderr, meta), sha256_of(Path(path))


def apply_flat(frame: Any, flat: FlatField, name: str = "frame") -> Any:
    """The LinearFrame `frame` with its signal divided by the flat (same shape required)."""
    if frame.signal.shape != flat.flat.shape:
        raise ValueError(
            f"{name}: frame shape {frame.signal.shape} differs from the flat field's {flat.flat.shape}"
        )
    return dataclasses.replace(frame, signal=frame.signal / flat.flat)


def window_correction(flat: FlatField, mask: np.ndarray) -> float | None:
    """Mean of F over a window mask (the factor the flat divided that window by); None if empty."""
    if mask.shape != flat.flat.shape or not mask.any():
        return None
    return float(np.mean(flat.flat[mask], dtype=np.float64))

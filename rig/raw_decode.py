"""Decode a RAW file (DNG/NEF/CR2/ARW...) with rawpy to linear sensor values, without demosaicing.

What is returned is the CFA mosaic itself (`raw_image_visible`, copied before LibRaw closes the
file), its layout (`raw_pattern`, `raw_colors_visible`, `color_desc`) and the levels
(`black_level_per_channel`, `white_level`), so that a linear value per pixel is

    v_lin = (v - black[c]) / (white - black[c]),   c = raw_colors[y, x]        (units: full scale)

LibRaw does not always fail on a damaged file (a DNG whose pixel data was cut off or zero-filled can
decode as zeros with only a printed warning), so every decode is validated:
- TIFF-based files (DNG, NEF, CR2, ARW, ...): every strip/tile of every IFD must end inside the file;
- the mosaic passes `analysis.raw_validate.validate_mosaic`, the one check that analysis applies
  too: no value above the white level, not constant, not mostly at or below black, no zero block.
LibRaw's exceptions and its own stderr lines (and tifffile's) are turned into the one error below.
A file that fails raises `InvalidRawError` (a ValueError) naming the file and the reason.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from analysis.raw_validate import InvalidRawError, captured_stderr, opened_raw, validate_mosaic

__all__ = ["InvalidRawError", "RawImage", "decode_raw", "decode_raw_file", "exif_exposure", "validate"]

TIFF_MAGICS = (b"II*\x00", b"MM\x00*", b"IIRO", b"IIU\x00")  # TIFF LE/BE, Olympus ORF, Panasonic RW2


@dataclass
class RawImage:
    """The undemosaiced sensor data of one RAW file.

    cfa: HxW uint16 mosaic (visible area). colors: HxW uint8 channel index of each pixel (indices
    into color_desc). raw_pattern: 2x2 (or larger) channel index tile. black_level: per channel
    (same indices). white_level: the saturation value.
    """

    cfa: np.ndarray
    colors: np.ndarray
    raw_pattern: np.ndarray
    color_desc: str
    black_level: tuple[float, ...]
    white_level: int

    @property
    def cfa_pattern(self) -> str:
        """The repeating tile as colour letters in row-major order, e.g. "RGGB"."""
        return "".join(self.color_desc[int(i)] for i in self.raw_pattern.ravel())

    def black_map(self) -> np.ndarray:
        """Black level per pixel (float64, HxW), from the per-channel levels."""
        return np.asarray(self.black_level, dtype=np.float64)[self.colors]

    def linear(self) -> np.ndarray:
        """(v - black[c]) / (white - black[c]) per pixel, float64 (no clipping, no demosaic)."""
        black = self.black_map()
        return (self.cfa.astype(np.float64) - black) / (self.white_level - black)


def decode_raw(data: bytes, name: str = "<raw>") -> RawImage:
    """Decode and validate the bytes of a RAW file; raises InvalidRawError on any problem."""
    import rawpy

    if len(data) < 64:
        raise InvalidRawError(f"{name}: file too short ({len(data)} bytes)")
    if not any(data):
        raise InvalidRawError(f"{name}: file is zero-filled")
    if data[:4] in TIFF_MAGICS:
        _check_tiff_extents(data, name)
    with opened_raw(io.BytesIO(data), name) as (raw, visible):
        if raw.raw_type != rawpy.RawType.Flat:
            raise InvalidRawError(f"{name}: not a colour-filter-array raw ({raw.raw_type.name})")
        cfa = np.array(visible, dtype=np.uint16, copy=True)
        colors = np.array(raw.raw_colors_visible, dtype=np.uint8, copy=True)
        pattern = np.array(raw.raw_pattern, dtype=np.uint8, copy=True)
        desc = raw.color_desc.decode("ascii", "replace")
        black = tuple(float(b) for b in raw.black_level_per_channel)
        white = int(raw.white_level)
    image = RawImage(
        cfa=cfa, colors=colors, raw_pattern=pattern, color_desc=desc, black_level=black, white_level=white
    )
    validate(image, name)
    return image


def decode_raw_file(path: str | os.PathLike[str]) -> RawImage:
    """decode_raw on a file's content."""
    p = Path(path)
    return decode_raw(p.read_bytes(), p.name)


def validate(image: RawImage, name: str = "<raw>") -> None:
    """Refuse a mosaic that a damaged file decodes to: `analysis.raw_validate.validate_mosaic`, the
    check every RAW decode shares (values above white, mostly at or below black, zero blocks)."""
    cfa = image.cfa
    if cfa.ndim != 2 or cfa.size == 0:
        raise InvalidRawError(f"{name}: empty or non-2-D mosaic {cfa.shape}")
    if image.colors.shape != cfa.shape:
        raise InvalidRawError(f"{name}: colour map {image.colors.shape} does not match mosaic {cfa.shape}")
    if len(image.black_level) <= int(image.colors.max()):
        raise InvalidRawError(
            f"{name}: {len(image.black_level)} black levels for channel index {int(image.colors.max())}"
        )
    n = image.raw_pattern.shape[0]
    tile = np.asarray(image.black_level, dtype=np.float64)[image.colors[:n, :n]]
    if tile.shape != (n, n):  # a mosaic smaller than the CFA tile
        tile = np.full((1, 1), max(image.black_level))
    validate_mosaic(cfa, tile, image.white_level, name)


def exif_exposure(data: bytes) -> tuple[float | None, float | None]:
    """(ExposureTime in seconds, ISO) from a TIFF-based RAW's IFD0 or EXIF IFD; None where absent."""
    if data[:4] not in TIFF_MAGICS:
        return None, None
    import tifffile

    exposure: float | None = None
    iso: float | None = None
    try:
        with captured_stderr(), tifffile.TiffFile(io.BytesIO(data)) as tif:
            tags = tif.pages[0].tags
            found: dict[str, object] = {}
            exif = tags.get("ExifTag")
            if exif is not None and isinstance(exif.value, dict):
                found.update(exif.value)
            for key, code in (("ExposureTime", 33434), ("ISOSpeedRatings", 34855)):
                tag = tags.get(code)
                if tag is not None:
                    found.setdefault(key, tag.value)
    except Exception:  # unreadable metadata never makes a frame invalid
        return None, None
    value = found.get("ExposureTime")
    if isinstance(value, tuple) and len(value) == 2 and value[1]:
        exposure = float(value[0]) / float(value[1])
    elif isinstance(value, int | float):
        exposure = float(value)
    value = found.get("ISOSpeedRatings")
    if isinstance(value, tuple) and value:
        value = value[0]
    if isinstance(value, int | float):
        iso = float(value)
    if exposure is not None and not (np.isfinite(exposure) and exposure > 0):
        exposure = None
    if iso is not None and not (np.isfinite(iso) and iso > 0):
        iso = None
    return exposure, iso


def _check_tiff_extents(data: bytes, name: str) -> None:
    """Every strip/tile of every IFD (and SubIFD) must lie inside the file."""
    import tifffile

    size = len(data)
    try:
        with captured_stderr(), tifffile.TiffFile(io.BytesIO(data)) as tif:
            pages = list(tif.pages)
            seen = 0
            while pages and seen < 64:
                page = pages.pop(0)
                seen += 1
                offsets = getattr(page, "dataoffsets", ()) or ()
                counts = getattr(page, "databytecounts", ()) or ()
                for off, cnt in zip(offsets, counts, strict=False):
                    if off + cnt > size:
                        raise InvalidRawError(
                            f"{name}: truncated: image data ends at byte {off + cnt} of a {size}-byte file"
                        )
                for sub in getattr(page, "pages", None) or ():
                    pages.append(sub)
    except InvalidRawError:
        raise
    except Exception:  # tifffile cannot parse a vendor variant: leave the decision to LibRaw
        return

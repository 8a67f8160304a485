"""File encoders of the simulated camera: PNG (8-bit sRGB or 16-bit linear), 16-bit TIFF, DNG.

Every encoder is deterministic (no timestamps, no host names): the same pixels give the same bytes.

- "png8": what a webcam delivers: the linear signal s = (DN - black) / (white - black), clipped to
  [0, 1], through the sRGB transfer curve (IEC 61966-2-1, eq. E1), 8 bits, grey.
      V = 12.92 s (s <= 0.0031308),  V = 1.055 s^(1/2.4) - 0.055 otherwise              (E1)
- "png16" / "tiff16": the sensor's DN unchanged in a 16-bit grey container (a 12-bit sensor gives
  values up to 4095; PNG carries an sBIT chunk with the sensor's bit depth); black and white levels
  travel in the frame metadata.
- "dng": the DN as a Bayer colour-filter mosaic (PhotometricInterpretation CFA) with the DNG tags
  rawpy/LibRaw need: CFARepeatPatternDim / CFAPattern, BlackLevel, WhiteLevel, ColorMatrix1,
  AsShotNeutral. The simulated scene is grey, so all four CFA sites respond alike; nothing is
  demosaiced anywhere.
"""

from __future__ import annotations

import functools
import io
import struct
import zlib
from typing import Any

import numpy as np

_CFA_CODES = {"R": 0, "G": 1, "B": 2}


def _chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)


def encode_png(image: np.ndarray, significant_bits: int | None = None, level: int = 1) -> bytes:
    """A greyscale PNG of a uint8 or uint16 H x W array (zlib `level`, filter 'none')."""
    img = np.asarray(image)
    if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16) or 0 in img.shape:
        raise ValueError(f"encode_png: need a non-empty 2-D uint8/uint16 array (got {img.dtype} {img.shape})")
    h, w = img.shape
    depth = 8 * img.itemsize
    rows = np.zeros((h, 1 + w * img.itemsize), dtype=np.uint8)
    rows[:, 1:] = img.astype(">u2" if depth == 16 else np.uint8).view(np.uint8).reshape(h, -1)
    out = [b"\x89PNG\r\n\x1a\n", _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, depth, 0, 0, 0, 0))]
    if significant_bits is not None and significant_bits != depth:
        if not 1 <= significant_bits <= depth:
            raise ValueError(f"encode_png: significant_bits {significant_bits} outside 1..{depth}")
        out.append(_chunk(b"sBIT", bytes([significant_bits])))
    out += [_chunk(b"IDAT", zlib.compress(rows.tobytes(), level)), _chunk(b"IEND", b"")]
    return b"".join(out)


def encode_tiff(image: np.ndarray) -> bytes:
    """An uncompressed greyscale TIFF of a uint16 (or uint8) H x W array."""
    import tifffile

    img = np.asarray(image)
    if img.ndim != 2 or img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"encode_tiff: need a 2-D uint8/uint16 array (got {img.dtype} {img.shape})")
    buf = io.BytesIO()
    tifffile.imwrite(buf, img, photometric="minisblack", software="goniorig-sim", metadata=None)
    return buf.getvalue()


def encode_dng(
    raw: np.ndarray,
    black_level: int,
    white_level: int,
    cfa_pattern: str = "RGGB",
    camera: str = "goniorig simulated camera",
) -> bytes:
    """A DNG of the Bayer mosaic `raw` (uint16 H x W) that rawpy reads back pixel-exact.

    black_level / white_level in DN; cfa_pattern one of RGGB, BGGR, GRBG, GBRG (top-left 2 x 2).
    """
    import tifffile

    img = np.asarray(raw)
    if img.ndim != 2 or img.dtype != np.uint16:
        raise ValueError(f"encode_dng: need a 2-D uint16 array (got {img.dtype} {img.shape})")
    if len(cfa_pattern) != 4 or any(ch not in _CFA_CODES for ch in cfa_pattern):
        raise ValueError(f"encode_dng: cfa_pattern {cfa_pattern!r} is not a 2 x 2 Bayer pattern")
    if not 0 <= black_level < white_level <= 65535:
        raise ValueError(
            f"encode_dng: need 0 <= black_level < white_level <= 65535 ({black_level}, {white_level})"
        )
    identity = tuple(v for i in range(9) for v in ((1 if i % 4 == 0 else 0), 1))  # 3x3 I, SRATIONAL
    name = camera.encode("ascii") + b"\x00"
    tags: list[tuple[Any, ...]] = [
        (50706, "B", 4, (1, 4, 0, 0), True),  # DNGVersion
        (50707, "B", 4, (1, 1, 0, 0), True),  # DNGBackwardVersion
        (50708, "s", len(name), name, True),  # UniqueCameraModel
        (33421, "H", 2, (2, 2), True),  # CFARepeatPatternDim
        (33422, "B", 4, tuple(_CFA_CODES[ch] for ch in cfa_pattern), True),  # CFAPattern
        (50710, "B", 3, (0, 1, 2), True),  # CFAPlaneColor
        (50711, "H", 1, 1, True),  # CFALayout: rectangular
        (50713, "H", 2, (1, 1), True),  # BlackLevelRepeatDim
        (50714, "I", 1, int(black_level), True),  # BlackLevel
        (50717, "I", 1, int(white_level), True),  # WhiteLevel
        (50721, "r", 9, identity, True),  # ColorMatrix1 (SRATIONAL)
        (50728, "R", 3, (1, 1, 1, 1, 1, 1), True),  # AsShotNeutral (RATIONAL)
        (50778, "H", 1, 21, True),  # CalibrationIlluminant1: D65
    ]
    tags = [(code, _dtype(kind), n, val, w) for code, kind, n, val, w in tags]
    buf = io.BytesIO()
    tifffile.imwrite(
        buf,
        img,
        photometric=32803,  # CFA
        subfiletype=0,
        software="goniorig-sim",
        metadata=None,
        extratags=tags,
    )
    return buf.getvalue()


def _dtype(kind: str) -> int:
    """TIFF type codes: BYTE, ASCII, SHORT, LONG, RATIONAL, SRATIONAL."""
    return {"B": 1, "s": 2, "H": 3, "I": 4, "R": 5, "r": 10}[kind]


@functools.lru_cache(maxsize=16)
def srgb_table(black_level: int, white_level: int, max_dn: int) -> np.ndarray:
    """uint8 sRGB code (eq. E1) of every DN 0..max_dn."""
    dn = np.arange(max_dn + 1, dtype=float)
    s = np.clip((dn - black_level) / float(white_level - black_level), 0.0, 1.0)
    v = np.where(s <= 0.0031308, 12.92 * s, 1.055 * np.power(s, 1.0 / 2.4) - 0.055)
    return np.rint(255.0 * v).astype(np.uint8)


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Eq. E1 on linear values in [0, 1] (clipped), returning uint8 codes."""
    s = np.clip(np.asarray(linear, dtype=float), 0.0, 1.0)
    v = np.where(s <= 0.0031308, 12.92 * s, 1.055 * np.power(s, 1.0 / 2.4) - 0.055)
    return np.rint(255.0 * v).astype(np.uint8)


def srgb_decode(code: np.ndarray) -> np.ndarray:
    """Inverse of eq. E1: uint8 codes -> linear values in [0, 1]."""
    v = np.asarray(code, dtype=float) / 255.0
    return np.where(v <= 0.04045, v / 12.92, np.power((v + 0.055) / 1.055, 2.4))


def encode_frame(
    dn: np.ndarray,
    output: str,
    bit_depth: int,
    black_level: int,
    cfa_pattern: str = "RGGB",
    png_level: int = 1,
    tone: np.ndarray | None = None,
    transfer: str = "srgb",
) -> tuple[bytes, str, np.ndarray, dict[str, Any]]:
    """Encode sensor DN as the configured file: (payload, suffix, pixels, meta).

    meta holds pixel_format, bit_depth, black_level and white_level of the *file's* pixels.
    tone: a DN -> code table (sim.sensor.tone_table) replacing the sRGB curve of png8 (uint8) or
    encoding 16-bit files (uint16: pixel_format "encoded16", levels 0 / 65535); `transfer` names it.
    """
    white = 2**bit_depth - 1
    if tone is not None and output in ("png16", "tiff16"):
        pixels = tone[dn]
        meta = {
            "pixel_format": "encoded16",
            "bit_depth": 16,
            "black_level": 0,
            "white_level": 65535,
            "transfer": transfer,
            "sensor_black_level": black_level,
            "sensor_white_level": white,
        }
        if output == "png16":
            return encode_png(pixels, level=png_level), ".png", pixels, meta
        return encode_tiff(pixels), ".tiff", pixels, meta
    if output == "png8":
        pixels = (tone if tone is not None else srgb_table(black_level, white, white))[dn]
        meta = {
            "pixel_format": "srgb8",
            "bit_depth": 8,
            "black_level": 0,
            "white_level": 255,
            "transfer": transfer if tone is not None else "srgb",
            "sensor_black_level": black_level,
            "sensor_white_level": white,
        }
        return encode_png(pixels, level=png_level), ".png", pixels, meta
    meta = {"bit_depth": bit_depth, "black_level": black_level, "white_level": white}
    if output == "png16":
        return (
            encode_png(dn, significant_bits=bit_depth, level=png_level),
            ".png",
            dn,
            {"pixel_format": "linear16", **meta},
        )
    if output == "tiff16":
        return encode_tiff(dn), ".tiff", dn, {"pixel_format": "linear16", **meta}
    if output == "dng":
        return (
            encode_dng(dn, black_level, white, cfa_pattern),
            ".dng",
            dn,
            {"pixel_format": "raw", "cfa_pattern": cfa_pattern, **meta},
        )
    raise ValueError(f"scene.sensor.output: unknown output {output!r}")

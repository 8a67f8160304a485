"""The one validation every RAW decode goes through, in capture (rig) and analysis alike.

LibRaw does not always fail on a damaged file: a truncated, zero-filled or pixel-stripped file can
decode as zeros, as mostly zeros with a few random values, or even with values above the white
level, with at most a line printed to stderr. So every decoded mosaic v (uint16, H x W, one colour
per pixel; black level b(y, x) of its colour, white level W) is checked, and refused when

1. any value lies above the white level: max v > W (no ADC gives that);
2. the mosaic is constant (one value everywhere);
3. it sits mostly at or below black: #{v(y, x) <= b(y, x)} / (H W) > MOSTLY_BLACK (0.9). A real
   dark frame has read noise around the black level: with Gaussian noise of sigma DN on an
   integer black, P(v <= b) = Phi(0.5 / sigma), 0.69 at sigma = 1 DN and 0.9 only at 0.39 DN;
4. it holds a zero block anywhere: an aligned BLOCK x BLOCK (16 x 16) tile of zeros (so any
   all-zero rectangle of at least 32 x 32 pixels, wherever it lies, is found), a run of at least
   two all-zero rows, or all-zero rows at the bottom (a truncated tail).

The checks read the mosaic in strips (no full-frame temporary array): four vectorised passes for a
healthy frame, far less than LibRaw's unpack itself (bench/bench_raw_window.py).

`opened_raw` opens and unpacks a file with rawpy (imported lazily) and turns every LibRaw
exception, and LibRaw's own stderr lines, into one `InvalidRawError` naming the file and the
reason. `RAW_SUFFIXES` lists the LibRaw formats: a file with one of these suffixes is RAW even where
OpenCV could open it (it would return the embedded thumbnail). Pure numpy besides rawpy; `rig`
imports this module (the one exception to "rig imports nothing of ours", docs/architecture.md).
"""

from __future__ import annotations

import io
import logging
import os
import sys
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

log = logging.getLogger(__name__)

MOSTLY_BLACK = 0.9  # refuse when more than this fraction of the pixels is at or below black
BLOCK = 16  # side of the aligned all-zero tiles that are refused (pixels)

# LibRaw's common formats (hardware-notes.md, "rawpy / LibRaw"); lower case, with the dot
RAW_SUFFIXES = frozenset(
    ".3fr .ari .arw .bay .cap .cr2 .cr3 .crw .dcr .dcs .dng .drf .eip .erf .fff .iiq .k25 .kdc .mdc "
    ".mef .mos .mrw .nef .nrw .orf .pef .ptx .pxn .r3d .raf .raw .rw2 .rwl .rwz .sr2 .srf .srw .x3f"
    .split()
)


class InvalidRawError(ValueError):
    """A RAW file that cannot be decoded or whose decoded data fails validation."""


def is_raw_suffix(suffix: str) -> bool:
    """True for the suffix (".kdc", ".NEF", ...) of a LibRaw format."""
    return suffix.lower() in RAW_SUFFIXES


def phase_black(
    raw_pattern: np.ndarray, black_per_channel: Sequence[float], top_margin: int = 0, left_margin: int = 0
) -> np.ndarray:
    """n x n black level [DN] of each phase of the visible image: pixel (y, x) has black
    phase[y % n, x % n] = black[raw_pattern[(y + top) % n, (x + left) % n]]."""
    pattern = np.asarray(raw_pattern, dtype=np.intp)
    black = np.asarray(black_per_channel, dtype=np.float64)
    n = pattern.shape[0]
    idx = (np.arange(n)[:, None] + top_margin) % n, (np.arange(n)[None, :] + left_margin) % n
    colours = pattern[idx]
    if colours.max() >= black.size:
        raise InvalidRawError(f"{black.size} black levels for channel index {int(colours.max())}")
    return black[colours]


def validate_mosaic(cfa: np.ndarray, black: np.ndarray | float, white_level: float, name: str) -> None:
    """Refuse a mosaic a damaged file decodes to (rules 1-4 of the module docstring).

    cfa: H x W (one colour per pixel) or H x W x C (one plane per colour) integer codes [DN].
    black: scalar, an n x n per-phase array (`phase_black`) for H x W, or C values for H x W x C.
    Raises InvalidRawError("NAME: reason").

    Cost: a few vectorised passes over row strips (max, min, two counts); the block-wise zero
    search runs only when the mosaic holds at least BLOCK^2 zeros (never for a healthy frame whose
    black level is above 0).
    """
    if cfa.ndim == 3:
        blacks = np.broadcast_to(np.asarray(black, dtype=np.float64).ravel(), (cfa.shape[2],))
        for c in range(cfa.shape[2]):
            validate_mosaic(cfa[:, :, c], float(blacks[c]), white_level, f"{name} (plane {c})")
        return
    if cfa.ndim != 2 or cfa.size == 0:
        raise InvalidRawError(f"{name}: empty or non-2-D mosaic {cfa.shape}")
    phases = np.atleast_2d(np.asarray(black, dtype=np.float64))
    n = phases.shape[0]
    if phases.shape != (n, n):
        raise InvalidRawError(f"{name}: black level tile {phases.shape} is not square")
    if not white_level > phases.max():
        raise InvalidRawError(f"{name}: white level {white_level:g} not above black {phases.max():g}")
    h, w = cfa.shape
    rows = max(STRIP_PIXELS // w, n) // n * n  # strips of whole CFA tiles: no full-frame temporary
    vmax, vmin, zeros, at_top_black = 0, None, 0, 0
    top = float(phases.max())
    for r0 in range(0, h, rows):
        strip = cfa[r0 : r0 + rows]
        vmax = max(vmax, int(strip.max()))
        low = int(strip.min())
        vmin = low if vmin is None else min(vmin, low)
        zeros += strip.size - int(np.count_nonzero(strip))
        at_top_black += int(np.count_nonzero(strip <= top))
    if vmax > white_level:
        y, x = _first(cfa, lambda s: s > white_level)
        raise InvalidRawError(
            f"{name}: value {vmax} above the white level {white_level:g} (row {y}, column {x}): "
            "damaged pixel data"
        )
    if vmin == vmax:
        raise InvalidRawError(f"{name}: constant mosaic (every pixel = {vmin}): zero-filled or truncated")
    # v <= black_c implies v <= max black: count per phase only when the cheap bound is over the limit
    if at_top_black > MOSTLY_BLACK * cfa.size:
        fraction = _fraction_at_black(cfa, phases, rows)
        if fraction > MOSTLY_BLACK:
            raise InvalidRawError(
                f"{name}: {100 * fraction:.1f} % of the mosaic at or below the black level "
                f"(limit {100 * MOSTLY_BLACK:g} %): zero-filled or stripped pixel data"
            )
    if zeros >= min(BLOCK * BLOCK, w):  # enough zeros for a zero tile or a zero row: look for them
        _check_zero_blocks(cfa, name)


STRIP_PIXELS = 1 << 20  # pixels per strip of the validation passes (a 2 MB uint16 slice)


def _first(cfa: np.ndarray, test: Any) -> tuple[int, int]:
    """(row, column) of the first pixel for which test(strip) holds."""
    rows = max(STRIP_PIXELS // cfa.shape[1], 1)
    for r0 in range(0, cfa.shape[0], rows):
        hit = np.argwhere(test(cfa[r0 : r0 + rows]))
        if hit.size:
            return r0 + int(hit[0, 0]), int(hit[0, 1])
    return -1, -1


def _fraction_at_black(cfa: np.ndarray, phases: np.ndarray, rows: int) -> float:
    n = phases.shape[0]
    count = 0
    for r0 in range(0, cfa.shape[0], rows):  # rows is a multiple of n: phase dy starts at row dy
        strip = cfa[r0 : r0 + rows]
        for dy in range(n):
            for dx in range(n):
                count += int(np.count_nonzero(strip[dy::n, dx::n] <= phases[dy, dx]))
    return count / cfa.size


def _check_zero_blocks(cfa: np.ndarray, name: str) -> None:
    """An aligned BLOCK x BLOCK all-zero tile, then all-zero rows (runs of two or more, or a tail)."""
    h, w = cfa.shape
    starts = np.arange(0, w, BLOCK)
    full_tiles = w // BLOCK
    zero_rows = np.zeros(h, dtype=bool)
    for r0 in range(0, h, BLOCK):
        strip = cfa[r0 : r0 + BLOCK]
        tiles = np.maximum.reduceat(strip, starts, axis=1)  # rows x tiles: max of each row piece
        zero_rows[r0 : r0 + strip.shape[0]] = tiles.max(axis=1) == 0
        if strip.shape[0] == BLOCK and full_tiles:
            empty = np.flatnonzero(tiles.max(axis=0)[:full_tiles] == 0)
            if empty.size:
                raise InvalidRawError(
                    f"{name}: all-zero {BLOCK}x{BLOCK} block at column {int(starts[empty[0]])}, row {r0}: "
                    "zero-filled or truncated pixel data"
                )
    _check_zero_rows(zero_rows, name)


def _check_zero_rows(zero_rows: np.ndarray, name: str) -> None:
    h = zero_rows.size
    if zero_rows[-1]:
        tail = int(np.argmax(~zero_rows[::-1]))
        raise InvalidRawError(
            f"{name}: last {tail} of {h} rows are all zero: truncated or zero-filled pixel data"
        )
    runs = np.flatnonzero(zero_rows[1:] & zero_rows[:-1])
    if runs.size:
        y = int(runs[0])
        end = y + int(np.argmax(~zero_rows[y:]))
        raise InvalidRawError(f"{name}: rows {y}-{end - 1} of {h} are all zero: zero-filled pixel data")


@contextmanager
def captured_stderr() -> Iterator[list[str]]:
    """Capture what is printed to stderr during the block, at both levels: the process's file
    descriptor 2 (where LibRaw's C code prints) and Python's `sys.stderr` (where tifffile's log
    warnings go); the yielded list receives the captured lines afterwards."""
    lines: list[str] = []
    python_level = io.StringIO()
    previous = sys.stderr
    try:
        previous.flush()
    except (AttributeError, ValueError, OSError):
        pass
    try:
        saved = os.dup(2)
    except OSError:  # no stderr descriptor at all: capture the Python level only
        saved = -1
    with tempfile.TemporaryFile() as sink:
        if saved >= 0:
            os.dup2(sink.fileno(), 2)
        sys.stderr = python_level
        try:
            yield lines
        finally:
            sys.stderr = previous
            if saved >= 0:
                os.dup2(saved, 2)
                os.close(saved)
            sink.seek(0)
            text = sink.read().decode("utf-8", "replace") + python_level.getvalue()
            lines.extend(s.strip() for s in text.splitlines() if s.strip())


def _strip_name(line: str, name: str, path: str) -> str:
    for prefix in (f"{path}: ", f"{name}: ", "unknown file: "):  # LibRaw names a memory buffer so
        if line.startswith(prefix):
            return line[len(prefix) :]
    return line


@contextmanager
def opened_raw(source: str | Path | IO[bytes], name: str) -> Iterator[tuple[Any, np.ndarray]]:
    """(rawpy object, visible mosaic view) of `source` (a path or a binary file object), unpacked.

    Every LibRaw exception raised while opening, unpacking or inside the block becomes
    InvalidRawError("NAME: LibRaw cannot decode it: <reason>[; LibRaw: <its stderr line>]"); LibRaw's
    stderr lines never reach the terminal (they are logged at debug level when the decode succeeds).
    The mosaic is a view into LibRaw's buffer: copy what must outlive the block.
    """
    import rawpy  # lazily: only RAW frames need LibRaw

    path = str(source) if isinstance(source, str | Path) else name
    failure: str | None = None
    with captured_stderr() as printed:
        try:
            with rawpy.imread(str(source) if isinstance(source, str | Path) else source) as raw:
                visible = raw.raw_image_visible  # the unpack: LibRawIOError/DataError/TooBigError here
                yield raw, visible
        except rawpy.LibRawError as exc:
            reason = exc.args[0] if exc.args else ""
            if isinstance(reason, bytes):
                reason = reason.decode("utf-8", "replace")
            failure = f"{type(exc).__name__}: {reason or 'no reason given'}"
        except (OSError, MemoryError) as exc:
            failure = f"{type(exc).__name__}: {exc}"
    if failure is not None:
        said = "; ".join(_strip_name(s, name, path) for s in printed)
        extra = f" (LibRaw: {said})" if said else ""
        raise InvalidRawError(f"{name}: LibRaw cannot decode it: {failure}{extra}")
    for line in printed:
        log.debug("%s: LibRaw: %s", name, line)

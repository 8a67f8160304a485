"""The replay backend: a recorded session served back as a stage and a camera.

`ReplaySource` reads a session once (every checksum verified; excluded frames are not served).
`ReplayStage` moves instantly: `move_to(a)` advances to the next recorded visit commanded to `a`
(within 1e-6 deg) and `angle()` then reports that visit's recorded, verified read-back angle.
`ReplayCamera` serves the recorded frames of the current visit byte for byte (payload, suffix and
meta as recorded; every RAW format decoded with rawpy, `is_raw_frame`); with the runner's
`frame_key(step, repeat)` hook it serves exactly that planned frame. Re-running the original
plan on this rig therefore reproduces the original session's commanded and measured angles and
every frame's SHA-256 (`gonio replay`).

Limitation: the stage finds visits by commanded angle in plan order, so a resumed replay whose
first remaining visit repeats an earlier angle (e.g. a reference at 0 deg) reports the measured
angle of the earliest such visit; the frames themselves are still served by (step, repeat).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from acquisition.config import ReplayCameraConfig, ReplayStageConfig
from acquisition.reader import FrameEntry, SessionData, read_session
from acquisition.resume import recorded_steps
from rig.protocols import Frame, RigError

_ANGLE_EPS = 1e-6


# what OpenCV decodes as an ordinary image; every other suffix of a recorded frame is a camera RAW
# format (LibRaw's .kdc, .crw, .mrw, .x3f, .iiq, .raf, .rw2, .nef, .cr2, .cr3, .dng, ...), which
# OpenCV would read as its embedded thumbnail
IMAGE_SUFFIXES = frozenset(
    ".png .tif .tiff .jpg .jpeg .jpe .jp2 .bmp .dib .pbm .pgm .ppm .pnm .webp .exr".split()
)


def is_raw_frame(suffix: str, meta: dict[str, Any] | None = None) -> bool:
    """A recorded frame is RAW when its meta says so (pixel_format "raw") or its suffix is not an
    ordinary image format."""
    if meta and meta.get("pixel_format") == "raw":
        return True
    return suffix.lower() not in IMAGE_SUFFIXES


def decode_pixels(payload: bytes, suffix: str, name: str, meta: dict[str, Any] | None = None) -> np.ndarray:
    """Pixels of a stored frame: PNG/TIFF through OpenCV, every RAW format through rawpy (the CFA
    mosaic, no demosaic; `is_raw_frame`)."""
    if is_raw_frame(suffix, meta):
        import rawpy  # lazily: only a replay of RAW sessions needs it

        try:
            with _quiet_stderr(), rawpy.imread(io.BytesIO(payload)) as raw:
                return np.array(raw.raw_image_visible, copy=True)
        except (rawpy.LibRawError, ValueError, OSError) as exc:  # type: ignore[attr-defined]
            raise RigError(f"replay: cannot decode {name} as RAW ({exc})", kind="invalid-frame") from None
    import cv2  # lazily: only a replay needs to decode images here

    # a damaged file is reported by us, in one line; silence OpenCV's own stderr logging of it
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)

    try:
        image = cv2.imdecode(np.frombuffer(payload, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:  # e.g. a header declaring more than CV_IO_MAX_IMAGE_PIXELS
        reason = getattr(exc, "err", None) or "OpenCV error"
        raise RigError(f"replay: cannot decode {name} ({reason})", kind="invalid-frame") from None
    if image is None:
        raise RigError(f"replay: cannot decode {name}", kind="invalid-frame")
    return image


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """File descriptor 2 to /dev/null for the block: LibRaw prints "Unexpected end of file" from C
    beside our own one-line error. (analysis.raw_validate.captured_stderr does the same and keeps the
    lines; acquisition may not import it.)"""
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


class ReplaySource:
    """A session loaded for replay: verified frames by (step, repeat) and the visits in order."""

    def __init__(self, session: str | Path) -> None:
        """Read and verify `session` (ValueError if it is not a readable session)."""
        self.data: SessionData = read_session(session, verify=True)
        self.frames: dict[tuple[int, int], FrameEntry] = self.data.frames_by_key()
        steps = recorded_steps(self.data)
        visits: dict[int, float] = {}
        for s in steps:
            visits.setdefault(s.step, s.angle_deg)
        self.visits: list[tuple[int, float]] = sorted(visits.items())
        self.cursor = -1
        self.next_repeat = 0
        self.key: tuple[int, int] | None = None
        self.light = True

    def identity(self, part: str) -> dict[str, Any]:
        """What a replay backend says about itself: the session and the `part` it was recorded with."""
        rig = self.data.start.get("rig") or {}
        return {
            "backend": "replay",
            "session": str(self.data.path),
            "session_id": self.data.session_id,
            "recorded_with": rig.get(part),
        }

    @property
    def step(self) -> int | None:
        """The current visit's step number (None before the first move)."""
        return self.visits[self.cursor][0] if self.cursor >= 0 else None

    def advance_to(self, angle_deg: float) -> None:
        """Go to the next recorded visit commanded to `angle_deg` (or stay if it is the current one
        and nothing was captured there yet); RigError(out-of-range) if there is none."""
        for i in range(self.cursor + 1, len(self.visits)):
            if abs(self.visits[i][1] - angle_deg) <= _ANGLE_EPS:
                self.cursor, self.next_repeat, self.key = i, 0, None
                return
        raise RigError(
            f"replay: the session {self.data.path} has no further visit at {angle_deg:g} deg",
            kind="out-of-range",
        )

    def measured_deg(self) -> float:
        """Recorded read-back angle of the current visit (its commanded angle if no frame survived)."""
        step = self.step
        if step is None:
            return self.visits[0][1] if self.visits else 0.0
        for (s, _r), entry in sorted(self.frames.items()):
            if s == step:
                return entry.measured_deg
        return self.visits[self.cursor][1]

    def next_frame(self) -> FrameEntry:
        """The frame named by the last frame_key, else the next repeat of the current visit."""
        step = self.step
        if step is None:
            raise RigError("replay: capture before the first move", kind="invalid-frame")
        key = self.key if self.key is not None and self.key[0] == step else (step, self.next_repeat)
        self.key = None
        entry = self.frames.get(key)
        if entry is None:
            raise RigError(
                f"replay: the session has no verified frame for step {key[0]} repeat {key[1]}",
                kind="dropped-frame",
            )
        self.next_repeat = key[1] + 1
        return entry


class ReplayStage:
    """`rig.protocols.Stage` over a recorded session (instant moves to the recorded angles)."""

    def __init__(self, cfg: ReplayStageConfig, source: ReplaySource | None = None) -> None:
        """Serve `cfg.session` (or a shared `source`)."""
        self.cfg = cfg
        self.source = source or ReplaySource(cfg.session)
        self.enabled = False
        self._closed = False

    def limits(self) -> tuple[float, float]:
        """(min_deg, max_deg) from the config."""
        return (self.cfg.min_deg, self.cfg.max_deg)

    def enable(self, on: bool) -> None:
        """Record the torque state."""
        self._check()
        self.enabled = bool(on)

    def move_to(self, angle_deg: float) -> None:
        """Advance to the next recorded visit at `angle_deg`."""
        self._check()
        lo, hi = self.limits()
        if not lo <= angle_deg <= hi:
            message = f"replay: goal {angle_deg:g} deg outside [{lo:g}, {hi:g}] deg"
            raise RigError(message, kind="out-of-range")
        self.source.advance_to(angle_deg)

    def angle(self) -> float:
        """The recorded read-back angle of the current visit."""
        self._check()
        return self.source.measured_deg()

    def is_moving(self) -> bool:
        """Never moving: replayed moves are instant."""
        self._check()
        return False

    def max_speed_deg_s(self) -> float:
        """A nominal 1000 deg/s (moves are instant)."""
        return 1000.0

    def identity(self) -> dict[str, Any]:
        """The replayed session and the stage it was recorded with."""
        return self.source.identity("stage")

    def close(self) -> None:
        """Torque off; safe to call twice."""
        self.enabled = False
        self._closed = True

    def _check(self) -> None:
        if self._closed:
            raise RigError("replay stage is closed", kind="port-lost")


class ReplayCamera:
    """`rig.protocols.Camera` serving the recorded frames of the stage's current visit."""

    def __init__(self, cfg: ReplayCameraConfig, source: ReplaySource | None = None) -> None:
        """Serve `cfg.session` (or a shared `source`)."""
        self.cfg = cfg
        self.source = source or ReplaySource(cfg.session)
        self.exposure_s: float | None = None
        self.gain: float | None = None
        self._closed = False

    def configure(self, exposure_s: float, gain: float) -> None:
        """Accepted and recorded; the served frames keep their recorded exposure."""
        self.exposure_s, self.gain = exposure_s, gain

    def flush(self) -> None:
        """Nothing is buffered."""

    def set_light(self, on: bool) -> None:
        """Accepted (the recorded dark frames are served at dark visits)."""
        self.source.light = bool(on)

    def frame_key(self, step: int, repeat: int) -> None:
        """Serve planned frame (step, repeat) next."""
        self.source.key = (step, repeat)

    def capture(self) -> Frame:
        """The recorded frame, byte for byte, with its recorded meta."""
        if self._closed:
            raise RigError("replay camera is closed", kind="port-lost")
        entry = self.source.next_frame()
        payload = entry.path.read_bytes()
        if hashlib.sha256(payload).hexdigest() != entry.sha256:
            message = f"replay: {entry.record['file']} changed since it was verified"
            raise RigError(message, kind="invalid-frame")
        suffix = entry.path.suffix
        meta = entry.meta
        meta.setdefault("exposure_s", entry.exposure_s)
        meta.setdefault("gain", entry.gain)
        pixels = decode_pixels(payload, suffix, entry.record["file"], meta)
        return Frame(payload=payload, suffix=suffix, pixels=pixels, meta=meta)

    def identity(self) -> dict[str, Any]:
        """The replayed session and the camera it was recorded with."""
        return self.source.identity("camera")

    def close(self) -> None:
        """Safe to call twice."""
        self._closed = True

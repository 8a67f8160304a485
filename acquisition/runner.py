"""The runner: for every visit of a plan, move, settle, verify, flush, (auto-expose), capture, write.

Per visit (one `step` of the plan):

1. `stage.move_to(target)`, then poll `is_moving()` and `angle()` every `poll_s` until the stage is
   settled: not moving AND |angle - target| <= tolerance_deg; dwell `settle_s`, then read back
   again: still settled = verified. The move times out after
   `move_timeout_factor * |target - start| / max_speed_deg_s() + settle_s + move_timeout_margin_s`;
   an unverified angle is re-commanded up to `move_retries` times, then it is a fault
   (RigError kind "stall"). A frame is never captured at an unverified angle.
2. `camera.flush()` (stale buffers after the move).
3. Auto-exposure (plan.exposure.mode = "auto", light and reference visits): probe frames, not
   recorded, scale the exposure by target / level until the mean linear level of the central crop is
   within `tolerance` of `target_fraction` (clamped to [min_s, max_s]); the chosen exposure is in
   every frame record and in an "auto-exposure" event.
4. Capture the visit's frames; each is validated (non-empty payload, finite pixels, sane shape, not
   constant when `reject_constant`, not byte-identical to the previous frame when
   `reject_identical`); an invalid frame is re-captured up to `capture_retries` times, then it is a
   fault (kind "invalid-frame"). Valid frames go to the session writer.

Fault handling: a RigError with `transient=True` (timeout, CRC, dropped frame, ...) is retried
`io_retries` times (`capture_retries` for a capture) with exponential backoff from `backoff_s`,
each retry an event; when retries run out, or for a non-transient RigError, the runner raises
RigError and the caller aborts the session. The runner checks `StopRequest` before every frame.

Optional camera hooks (duck-typed, not in rig.protocols): `set_light(on: bool)` switches the light
for dark frames (a plan with dark frames needs it: the dry run refuses otherwise);
`frame_key(step: int, repeat: int)` tells the camera which planned frame comes next (the replay
camera serves exactly that frame; a simulated camera may seed its noise with it so that a resumed
session is identical to an uninterrupted one); `set_target(name: str)` puts "reference" (the
white standard) in view for a white-reference visit and "sample" back after it (the dry run
refuses a white visit otherwise).

Bracket (`plan.bracket`): before each frame of a light, reference, white or dark visit the camera is
configured to base * `Step.exposure_scale` (`bracket_exposure`), and set back to the base after
the visit; the dark check compares levels divided by the scale.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from acquisition.config import PlanConfig
from acquisition.plan import Step, visits
from acquisition.progress import NullProgress, Progress
from acquisition.session import SessionWriter
from acquisition.signals import StopRequest
from rig.protocols import Frame, Rig, RigError

T = TypeVar("T")
_MAX_DIM = 100_000
_BLACK_RATIO = 0.25  # a light frame below this fraction of its predecessor's level is suspect
_BLACK_MIN_LEVEL = 0.002  # ... when the predecessor was at least this bright (fraction of full scale)
_BLACK_CONFIRMATIONS = 2


@dataclass
class RunOutcome:
    """How a run ended: "complete" or "interrupted" (faults raise RigError)."""

    status: str
    reason: str
    frames_written: int
    retries: int = 0
    events: list[dict[str, Any]] = field(default_factory=list)


def srgb_to_linear(v: np.ndarray) -> np.ndarray:
    """sRGB EOTF (IEC 61966-2-1) for values in [0, 1]."""
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4)


_SRGB_LUT = srgb_to_linear(np.arange(256) / 255.0)


def frame_level(frame: Frame) -> tuple[float, float]:
    """(mean linear level in [0, 1], saturated fraction) of the central half of a frame.

    Linear formats: (v - black) / (white - black); "srgb8": the sRGB EOTF of v / 255 (a lookup
    table). The crop is subsampled with a stride of up to 4 rows and columns (1 below 256 px):
    plenty for a level estimate, at a fraction of the cost.
    """
    px = np.asarray(frame.pixels)
    h, w = px.shape[:2]
    sy, sx = max(1, h // 128), max(1, w // 128)
    sy, sx = min(sy, 4), min(sx, 4)
    crop = px[h // 4 : max(h // 4 + 1, 3 * h // 4) : sy, w // 4 : max(w // 4 + 1, 3 * w // 4) : sx]
    meta = frame.meta
    fmt = meta.get("pixel_format", "srgb8")
    if fmt == "srgb8" and px.dtype == np.uint8:
        white = 255.0
        level = float(np.mean(_SRGB_LUT[crop]))
    else:
        default_white = 255.0 if px.dtype == np.uint8 else 65535.0
        black_raw = meta.get("black_level", 0.0) or 0.0  # RAW frames: one level per CFA channel
        black = float(np.mean(black_raw)) if isinstance(black_raw, list | tuple) else float(black_raw)
        white = float(meta.get("white_level", default_white) or default_white)
        span = max(white - black, 1.0)
        level = float((np.mean(crop, dtype=np.float64) - black) / span)
    saturated = float(np.count_nonzero(crop >= white)) / max(crop.size, 1)
    return min(max(level, 0.0), 1.0), saturated


def _is_constant(px: np.ndarray) -> bool:
    """All pixels equal; a strided sample settles the usual (non-constant) case cheaply."""
    flat = px.reshape(-1)
    sample = flat[:: max(1, flat.size // 4096)]
    if sample.min() != sample.max():
        return False
    return bool(flat.min() == flat.max())


def validate_frame(frame: Frame, previous_sha: str | None, cfg: PlanConfig) -> tuple[str, str | None]:
    """(sha256 of the payload, reason the frame is invalid or None)."""
    payload = frame.payload
    if not isinstance(payload, bytes | bytearray | memoryview) or len(payload) == 0:
        return "", "empty payload"
    sha = hashlib.sha256(payload).hexdigest()
    px = frame.pixels
    if not isinstance(px, np.ndarray) or px.size == 0 or px.ndim not in (2, 3):
        return sha, f"pixels are not a 2-D/3-D image (shape {getattr(px, 'shape', None)})"
    if any(d > _MAX_DIM for d in px.shape):
        return sha, f"absurd image dimensions {px.shape}"
    if px.dtype.kind == "f" and not np.all(np.isfinite(px)):
        return sha, "non-finite pixel values"
    if px.dtype.kind not in "uif":
        return sha, f"unsupported pixel dtype {px.dtype}"
    if cfg.reject_constant and _is_constant(px):
        return sha, f"constant frame (every pixel = {px.flat[0]}): black or blank"
    if cfg.reject_identical and previous_sha is not None and sha == previous_sha:
        return sha, "identical to the previous frame (stale buffer)"
    return sha, None


class Runner:
    """Runs planned frames on a rig into a session writer (see the module docstring)."""

    def __init__(
        self,
        rig: Rig,
        cfg: PlanConfig,
        writer: SessionWriter,
        progress: Progress | None = None,
        stop: StopRequest | None = None,
    ) -> None:
        """Bind the rig, the plan knobs, the writer, the progress display and the stop flag."""
        self.rig = rig
        self.cfg = cfg
        self.writer = writer
        self.progress = progress or NullProgress()
        self.stop = stop or StopRequest()
        self.retries = 0
        self._previous_sha: str | None = None
        self._exposure: float | None = None
        self._gain: float | None = None
        self._last_level: tuple[float, float] | None = None
        self._captured_sha: str | None = None
        self.recorded_exposures: dict[int, tuple[float, float]] = {}
        # resume: (step, repeat) -> (frame file, meta) of frames recorded before, for the dark check
        self.recorded_frames: dict[tuple[int, int], tuple[Path, dict[str, Any]]] = {}
        self._speed: float | None = None
        self._bracket_start: tuple[float, Any] | None = None
        self._frame_key = getattr(rig.camera, "frame_key", None)
        self._set_light = getattr(rig.camera, "set_light", None)
        self._set_target = getattr(rig.camera, "set_target", None)

    # --- events and retries ----------------------------------------------------------------------
    def event(self, level: str, kind: str, message: str, **extra: Any) -> None:
        """Record an event in the session and show it."""
        self.writer.event(level, kind, message, self.rig.clock.now(), **extra)
        if level != "info":
            self.progress.message(level, message)

    def call(self, what: str, fn: Callable[[], T], retries: int | None = None) -> T:
        """Call `fn`, retrying a transient RigError with exponential backoff; re-raise otherwise."""
        retries = self.cfg.io_retries if retries is None else retries
        delay = self.cfg.backoff_s
        attempt = 0
        while True:
            try:
                return fn()
            except RigError as exc:
                if not exc.transient:
                    raise
                if attempt >= retries:
                    message = f"{what}: {exc} (still failing after {retries} retries)"
                    raise RigError(message, kind=exc.kind, transient=False) from exc
                attempt += 1
                self.retries += 1
                message = f"{what}: {exc} (transient; retry {attempt}/{retries} in {delay:.3f} s)"
                self.event("warning", exc.kind, message, attempt=attempt)
                self.rig.clock.sleep(delay)
                delay *= 2

    # --- moving ----------------------------------------------------------------------------------
    def speed(self) -> float:
        """Profile velocity (deg/s) of the stage, asked once."""
        if self._speed is None:
            v = float(self.call("max_speed_deg_s", self.rig.stage.max_speed_deg_s))
            if not (math.isfinite(v) and v > 0):
                raise RigError(f"stage reports a profile velocity of {v} deg/s", kind="invalid-config")
            self._speed = v
        return self._speed

    def move(self, step: int, target: float) -> float:
        """Move to `target` (deg) and return the verified read-back angle (deg); RigError if not."""
        stage, clock, cfg = self.rig.stage, self.rig.clock, self.cfg
        tol = cfg.tolerance_deg
        pos = math.nan
        moving = True
        for attempt in range(cfg.move_retries + 1):
            here = float(self.call("read angle", stage.angle))
            self.call(f"move to {target:g} deg", lambda: stage.move_to(target))
            if math.isfinite(here):
                distance = abs(target - here)
            else:  # a read-back that is not a number: allow for the whole travel
                lo, hi = stage.limits()
                distance = abs(hi - lo)
            timeout = (
                cfg.move_timeout_factor * distance / self.speed() + cfg.settle_s + cfg.move_timeout_margin_s
            )
            deadline = clock.now() + timeout
            polls = int(math.ceil(timeout / cfg.poll_s)) + 10  # bounded even if the clock stood still
            for _ in range(polls):
                moving = bool(self.call("is_moving", stage.is_moving))
                pos = float(self.call("read angle", stage.angle))
                if not moving and abs(pos - target) <= tol:
                    if cfg.settle_s > 0:
                        clock.sleep(cfg.settle_s)
                        moving = bool(self.call("is_moving", stage.is_moving))
                        pos = float(self.call("read angle", stage.angle))
                    if not moving and abs(pos - target) <= tol and math.isfinite(pos):
                        return pos
                if clock.now() >= deadline:
                    break
                clock.sleep(min(cfg.poll_s, max(deadline - clock.now(), 0.0)) or cfg.poll_s)
            if attempt < cfg.move_retries:
                self.retries += 1
                self.event(
                    "warning",
                    "not-settled",
                    f"step {step}: read back {pos:.3f} deg (moving={moving}) not within {tol} deg of "
                    f"{target:g} deg after {timeout:.2f} s; re-commanding ({attempt + 1}/{cfg.move_retries})",
                )
        raise RigError(
            f"step {step}: stage did not settle within {tol} deg of {target:g} deg after "
            f"{cfg.move_retries + 1} attempts (read back {pos:.3f} deg, moving={moving})",
            kind="stall",
            transient=False,
        )

    # --- capturing -------------------------------------------------------------------------------
    def _black_drop(self, level: float, s: Step) -> str | None:
        """Why a light frame looks like the light went missing (see PlanConfig.confirm_black)."""
        if not self.cfg.confirm_black or s.kind == "dark":
            return None
        if self._last_level is None:  # the first frame of a run has no predecessor: judge it alone
            if level < _BLACK_MIN_LEVEL:
                return (
                    f"level {level:.4f} below {_BLACK_MIN_LEVEL} with no earlier frame to compare "
                    "(light missing?)"
                )
            return None
        last_level, last_angle = self._last_level
        near = abs(s.angle_deg - last_angle) <= 1.5 * self.cfg.step + 1e-9
        if near and last_level >= _BLACK_MIN_LEVEL and level < _BLACK_RATIO * last_level:
            return (
                f"level {level:.4f} far below {last_level:.4f} of the previous frame at "
                f"{last_angle:g} deg (light missing?)"
            )
        return None

    def _checks_dark(self, s: Step) -> bool:
        """The dark check judges light frames; of a bracket only the shortest exposure (the others
        may saturate, and a saturated level divided by its scale looks like a missing light)."""
        if s.kind == "dark":
            return False
        if self.cfg.bracket is None:
            return True
        return s.exposure_scale == 2.0 ** float(min(self.cfg.bracket.stops))

    def grab(self, what: str, s: Step | None = None) -> tuple[Frame, str, int]:
        """Capture one valid frame: (frame, sha256, attempts); invalid frames are re-captured."""
        camera = self.rig.camera
        retries = self.cfg.capture_retries
        confirmations = 0
        for attempt in range(retries + 1):
            if s is not None and self._frame_key is not None:
                self._frame_key(s.step, s.repeat)
            frame = self.call(what, camera.capture, retries=retries)
            sha, problem = validate_frame(frame, self._previous_sha, self.cfg)
            if problem is None and self.cfg.reject_identical and sha == self._captured_sha:
                problem = "identical to the previously captured (rejected) frame (stale buffer)"
            self._captured_sha = sha
            level = math.nan
            confirming = False
            dark: str | None = None
            if problem is None and s is not None and self.cfg.confirm_black and self._checks_dark(s):
                level = frame_level(frame)[0] / s.exposure_scale
                dark = self._black_drop(level, s)
                if dark is not None and confirmations < min(_BLACK_CONFIRMATIONS, retries - attempt):
                    confirmations += 1
                    confirming = True
                    problem = f"{dark}; re-capturing to confirm"
                elif dark is not None:
                    self.event("info", "dark-confirmed", f"{what}: {dark}; confirmed by re-capture")
            if problem is None:
                if confirmations and dark is None:  # the re-capture is bright: that was a black frame
                    self.event(
                        "warning",
                        "invalid-frame",
                        f"{what}: {confirmations} black frame(s) rejected (light missing at capture); "
                        "the re-capture is bright",
                    )
                if s is not None and not math.isnan(level):
                    self._last_level = (level, s.angle_deg)
                return frame, sha, attempt + 1
            if attempt < retries:
                self.retries += 1
                # a steep physical drop (grazing angles) is confirmed, not an error: log it as info
                self.event(
                    "info" if confirming else "warning",
                    "dark-check" if confirming else "invalid-frame",
                    f"{what}: {problem}; re-capturing ({attempt + 1}/{retries})",
                )
                self.call("flush camera", camera.flush)
            else:
                raise RigError(
                    f"{what}: {problem} (still invalid after {retries} re-captures)",
                    kind="invalid-frame",
                    transient=False,
                )
        raise AssertionError("unreachable")

    def auto_expose(self, first: Step) -> None:
        """Choose the exposure of this visit (plan.exposure.mode = "auto").

        A visit whose frames were partly recorded before (resume) keeps the recorded exposure, so
        all frames of a visit share one; otherwise probing starts from the previous visit's
        exposure (recorded, on resume). Probes announce themselves with the visit's first frame key,
        so that a simulated camera draws the same noise as in an uninterrupted run.
        """
        step = first.step
        ecfg = self.cfg.exposure
        camera = self.rig.camera
        if step in self.recorded_exposures:
            e, g = self.recorded_exposures[step]
            self.call("configure camera", lambda: camera.configure(e, g))
            self.call("flush camera", camera.flush)
            self._exposure, self._gain = e, g
            self.event("info", "auto-exposure", f"step {step}: exposure {e:.6g} s as recorded before",
                       step=step, exposure_s=e)
            return
        if self._exposure is None:
            earlier = [k for k in self.recorded_exposures if k < step]
            if earlier:
                self._exposure, self._gain = self.recorded_exposures[max(earlier)]
        exposure, gain = self._exposure, self._gain
        level = saturated = math.nan
        iterations = 0
        for _ in range(ecfg.max_iterations):
            iterations += 1
            if exposure is not None:
                e, g = exposure, (gain if gain is not None else 1.0)
                self.call("configure camera", lambda e=e, g=g: camera.configure(e, g))
                self.call("flush camera", camera.flush)
            if self._frame_key is not None:
                self._frame_key(first.step, first.repeat)
            probe, _, _ = self.grab(f"step {step}: auto-exposure probe")
            if exposure is None:
                exposure = float(probe.meta.get("exposure_s", ecfg.min_s))
                gain = float(probe.meta.get("gain", 1.0))
            level, saturated = frame_level(probe)
            if saturated > ecfg.saturation_fraction:
                proposal = exposure / 4.0
            elif abs(level / ecfg.target_fraction - 1.0) <= ecfg.tolerance:
                break
            else:
                proposal = exposure * ecfg.target_fraction / max(level, 1e-4)
            proposal = min(max(proposal, ecfg.min_s), ecfg.max_s)
            if math.isclose(proposal, exposure, rel_tol=1e-9):
                break  # clamped: the best we can do
            exposure = proposal
        assert exposure is not None
        e, g = exposure, (gain if gain is not None else 1.0)
        self.call("configure camera", lambda: camera.configure(e, g))
        self.call("flush camera", camera.flush)
        self._exposure, self._gain = e, g
        self.event(
            "info",
            "auto-exposure",
            f"step {step}: exposure {e:.6g} s after {iterations} probe(s), level {level:.3f}, "
            f"saturated {saturated:.4f}",
            step=step,
            exposure_s=e,
        )

    def bracket_base(self) -> tuple[float, float]:
        """(base exposure s, gain) of a bracket: auto-exposure's, else plan.bracket.base_s, else the
        camera's `exposure_s` / `gain` attributes; RigError(kind="invalid-config") when unknown."""
        assert self.cfg.bracket is not None
        cam = self.rig.camera
        gain = self._gain if self._gain is not None else getattr(cam, "gain", None)
        base = self._exposure
        if base is None:
            base = self.cfg.bracket.base_s or getattr(cam, "exposure_s", None)
            if self._bracket_start is None and isinstance(base, int | float):
                self._bracket_start = (float(base), gain)
            if self._bracket_start is not None:
                base, gain = self._bracket_start
        if not isinstance(base, int | float) or not isinstance(gain, int | float):
            raise RigError(
                "plan.bracket: the base exposure or gain of this camera is unknown; set "
                "plan.bracket.base_s or plan.exposure.mode = 'auto'",
                kind="invalid-config",
            )
        return float(base), float(gain)

    def bracket_exposure(self, s: Step) -> None:
        """Configure the camera for frame `s` of a bracketed visit (exposure = base * scale)."""
        if self.cfg.bracket is None:
            return
        base, gain = self.bracket_base()
        e = base * s.exposure_scale
        self.call("configure camera", lambda: self.rig.camera.configure(e, gain))

    def record(self, s: Step, measured: float) -> None:
        """Capture and store the planned frame `s`."""
        self.bracket_exposure(s)
        clock = self.rig.clock
        t_start = clock.now()
        frame, sha, attempts = self.grab(f"step {s.step} repeat {s.repeat} ({s.angle_deg:g} deg)", s)
        t_end = clock.now()
        exposure = frame.meta.get("exposure_s", self._exposure)
        gain = frame.meta.get("gain", self._gain)
        if not isinstance(exposure, int | float) or not isinstance(gain, int | float):
            raise RigError(
                f"step {s.step}: the camera's frame meta lacks exposure_s/gain", kind="invalid-frame"
            )
        fields = {
            "step": s.step,
            "repeat": s.repeat,
            "angle_deg": s.angle_deg,
            "measured_deg": measured,
            "kind": s.kind,
            "sweep": s.sweep,
            "exposure_s": float(exposure),
            "gain": float(gain),
            "t_start": t_start,
            "t_end": t_end,
            "attempts": attempts,
        }
        self.writer.write_frame(fields, frame, sha256=sha)
        self._previous_sha = sha
        self.progress.frame(s.step, s.repeat, s.kind, s.angle_deg, measured)

    def _light_on(self) -> None:
        try:
            self.call("light on", lambda: self._set_light(True))
        except RigError as exc:
            self.event("fault", exc.kind, f"could not switch the light back on: {exc}")
            raise

    # --- the plan --------------------------------------------------------------------------------
    def _level_from_recorded(self, before: Sequence[Step], done: set[tuple[int, int]]) -> None:
        """On resume, judge the next frame against the recorded frame an uninterrupted run saw last.

        The dark check compares a light frame with the previous light frame; when that one was
        recorded before the interruption, its level is read back from its file, so a resumed run
        makes the same re-capture decisions (and records the same bytes) as an uninterrupted one.
        """
        if not self.cfg.confirm_black or not self.recorded_frames:
            return
        prev = next((s for s in reversed(before) if self._checks_dark(s)), None)
        if prev is None or prev.key not in done or prev.key not in self.recorded_frames:
            return
        from acquisition.replay import decode_pixels

        path, meta = self.recorded_frames[prev.key]
        payload = path.read_bytes()
        pixels = decode_pixels(payload, path.suffix, path.name, meta)
        level = frame_level(Frame(payload, path.suffix, pixels, meta))[0] / prev.exposure_scale
        self._last_level = (level, prev.angle_deg)

    def run(self, steps: Sequence[Step], done: Iterable[tuple[int, int]] = ()) -> RunOutcome:
        """Record every planned frame not in `done`; RigError on a fault (the caller aborts)."""
        done = set(done)
        todo = [s for s in steps if s.key not in done]
        self.progress.start(len(steps), len(steps) - len(todo))
        written = 0
        position = {s.key: i for i, s in enumerate(steps)}
        for group in visits(todo):
            if self.stop.requested:
                return RunOutcome("interrupted", self.stop.reason, written, self.retries)
            first = group[0]
            self._level_from_recorded(steps[: position[first.key]], done)
            measured = self.move(first.step, first.angle_deg)
            self.call("flush camera", self.rig.camera.flush)
            dark = first.kind == "dark"
            white = first.kind == "white"
            if white:
                if self._set_target is None:
                    raise RigError("a white-reference visit needs a camera with set_target()",
                                   kind="invalid-config")
                self.call("show the white standard", lambda: self._set_target("reference"))
                self.call("flush camera", self.rig.camera.flush)
            if dark:
                if self._set_light is None:
                    raise RigError("dark frames need a camera with set_light()", kind="invalid-config")
                self.call("light off", lambda: self._set_light(False))
                self.call("flush camera", self.rig.camera.flush)
            elif self.cfg.exposure.mode == "auto":
                self.auto_expose(first)
            try:
                for s in group:
                    if self.stop.requested:
                        return RunOutcome("interrupted", self.stop.reason, written, self.retries)
                    self.record(s, measured)
                    written += 1
            finally:
                if dark:
                    self._light_on()
                if white:
                    self.call("show the sample", lambda: self._set_target("sample"))
                if self.cfg.bracket is not None:
                    base, gain = self.bracket_base()
                    self.call("configure camera", lambda b=base, g=gain: self.rig.camera.configure(b, g))
        return RunOutcome("complete", "all planned frames recorded", written, self.retries)

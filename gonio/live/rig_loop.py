"""The live loop: one thread owns the rig, captures frame after frame and runs the page's commands.

Stage and camera drivers are not thread-safe (one serial port, one V4L2 device), so nothing but
this thread touches them. The server's handlers only read the latest published view (`snapshot`)
and queue commands (`submit`), which run between two frames; `submit` waits for the result, so a
refused move (outside the limits, a hardware alert) comes back to the page as an error.

Torque goes on when the loop starts (the stage holds the sample where it was put) and off in
`close()`, which also closes the camera: called on every exit of `gonio live`, Ctrl-C included.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from rig.protocols import Rig, RigError

MAX_FPS = 10.0
ERROR_BACKOFF_S = 0.5


class LiveRig:
    """Continuous capture on `rig` with commands from other threads (module docstring)."""

    def __init__(self, rig: Rig, analysis: Any, backends: dict[str, str], max_fps: float = MAX_FPS) -> None:
        self.rig = rig
        self.analysis = analysis
        self.backends = dict(backends)
        self.min_period = 1.0 / max_fps
        self._commands: queue.Queue[tuple[Callable[[], Any], Future[Any]]] = queue.Queue()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._state: dict[str, Any] = {"frame": {"seq": 0}, "error": None}
        self._png: bytes = b""
        self._seq = 0
        self._fps = 0.0
        self._last_t: float | None = None
        self._target: float | None = None
        self._torque = False
        self._closed = False

    # --- other threads -----------------------------------------------------------------------
    def start(self) -> None:
        """Torque on, then start the capture thread."""
        self.rig.stage.enable(True)
        self._torque = True
        lo, hi = self.rig.stage.limits()
        self._state = {
            "angle_deg": float(self.rig.stage.angle()),
            "target_deg": None,
            "moving": False,
            "limits_deg": [lo, hi],
            "torque": True,
            "backends": self.backends,
            "exposure_s": None,
            "gain": None,
            "saturated_fraction": None,
            "black_fraction": None,
            "histogram": None,
            "window": None,
            "radiance": None,
            "frame": {"seq": 0, "fps": 0.0, "t": None},
            "error": None,
        }
        self._thread = threading.Thread(target=self._run, name="gonio-live-rig", daemon=True)
        self._thread.start()

    def snapshot(self) -> tuple[dict[str, Any], bytes]:
        """The latest state (a copy) and overlay PNG."""
        with self._lock:
            return dict(self._state), self._png

    def submit(self, fn: Callable[[], Any], timeout: float = 10.0) -> Any:
        """Run `fn` on the rig thread between frames and return its result (or raise its error)."""
        if self._thread is None or not self._thread.is_alive():
            raise RigError("live: the rig loop is not running", kind="port-lost")
        fut: Future[Any] = Future()
        self._commands.put((fn, fut))
        return fut.result(timeout=timeout)

    def move(self, angle_deg: float) -> float:
        """Command a move to `angle_deg` (deg); RigError out-of-range beyond the stage limits."""
        return self.submit(lambda: self._move(angle_deg))

    def step(self, delta_deg: float) -> float:
        """Move by `delta_deg` from the last commanded target (or the present angle)."""

        def go() -> float:
            base = self._target if self._target is not None else self.rig.stage.angle()
            return self._move(base + delta_deg)

        return self.submit(go)

    def configure(self, exposure_s: float, gain: float) -> None:
        """Set the camera's exposure (s) and gain; the camera's RigError if it refuses."""
        self.submit(lambda: self.rig.camera.configure(exposure_s, gain))

    def close(self) -> None:
        """Stop the thread, torque off (stage closed first), camera closed; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30.0)
        try:
            self.rig.close()
        finally:
            self._torque = False

    @property
    def torque(self) -> bool:
        """True while the loop holds the stage under torque."""
        return self._torque

    # --- the rig thread -----------------------------------------------------------------------
    def _move(self, angle_deg: float) -> float:
        if not math.isfinite(angle_deg):
            raise ValueError(f"angle_deg {angle_deg!r}: not a finite number")
        lo, hi = self.rig.stage.limits()
        if not lo <= angle_deg <= hi:
            raise RigError(
                f"{angle_deg:g} deg lies outside the stage limits [{lo:g}, {hi:g}] deg", kind="out-of-range"
            )
        self.rig.stage.move_to(angle_deg)
        self._target = float(angle_deg)
        return self._target

    def _drain(self) -> None:
        while True:
            try:
                fn, fut = self._commands.get_nowait()
            except queue.Empty:
                return
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn())
            except BaseException as exc:  # handed to the waiting handler
                fut.set_exception(exc)

    def _run(self) -> None:
        from gonio.live.view import analyse_frame

        while not self._stop.is_set():
            t0 = time.monotonic()
            self._drain()
            try:
                frame = self.rig.camera.capture()
                angle = float(self.rig.stage.angle())
                moving = bool(self.rig.stage.is_moving())
                view = analyse_frame(frame.pixels, frame.meta, angle, self.analysis)
            except Exception as exc:  # shown on the page; the loop goes on (a cable may come back)
                with self._lock:
                    self._state = {**self._state, "error": f"{type(exc).__name__}: {exc}"}
                self._stop.wait(ERROR_BACKOFF_S)
                continue
            now = time.monotonic()
            if self._last_t is not None:
                dt = now - self._last_t
                self._fps = 1.0 / dt if self._fps == 0.0 else 0.8 * self._fps + 0.2 / dt
            self._last_t = now
            self._seq += 1
            lo, hi = self.rig.stage.limits()
            state = {
                **view.state,
                "angle_deg": angle,
                "target_deg": self._target,
                "moving": moving,
                "limits_deg": [lo, hi],
                "torque": self._torque,
                "backends": self.backends,
                "frame": {"seq": self._seq, "fps": round(self._fps, 2), "t": time.time()},
                "error": None,
            }
            with self._lock:
                self._state, self._png = state, view.png
            self._stop.wait(max(0.0, self.min_period - (time.monotonic() - t0)))
        self._drain()

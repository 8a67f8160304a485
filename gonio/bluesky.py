"""goniorig's stage and camera as ophyd-async devices, for bluesky plans (`pip install goniorig[bluesky]`).

    from bluesky import RunEngine
    from bluesky.plans import scan
    from ophyd_async.plan_stubs import ensure_connected
    from gonio.bluesky import make_devices

    stage, camera = make_devices("configs/sim-sandpaper.toml")
    RE = RunEngine()
    RE(ensure_connected(stage, camera))      # builds the rig (gonio.backends.build_rig), torque on
    RE(scan([camera], stage, 0, 90, 19))     # 19 events: stage-readback (deg), camera-mean, camera-frame
    stage.close()                            # torque off, camera released (closes both devices)

- `GonioStage` (name "stage"): a bluesky Movable and Stoppable. Signals: `readback` (read-back angle,
  deg, hinted), `setpoint` (the last commanded angle, deg), `velocity` (profile velocity, deg/s,
  configuration). `set(angle)` moves and completes once the stage is settled as in a capture: not
  moving and within `[plan] tolerance_deg`, then `[plan] settle_s` waited; it fails with the
  RigError (out-of-range, stall: not settled within timeout_factor * distance / velocity + margin).
- `GonioCamera` (name "camera"): a bluesky Triggerable and Readable detector. `trigger()` captures
  one frame; `read()` gives `mean` (window mean radiance, full-scale units / s at unit gain,
  hinted), `stderr`, `valid`, `saturated_fraction` and `frame` (the decoded pixels, an array);
  configuration `exposure_s`, `gain`. The window and its mean are the live page's
  (`gonio.live.view.measure_frame`: the analysis' window detection on this one frame).

Both devices share one rig, built on the first `connect` (`ensure_connected`), and one worker
thread that alone calls the rig's drivers (they are not thread-safe); the RunEngine's event loop
never blocks on hardware. A simulated rig keeps its simulated clock (`[sim] realtime`): the
stage's settling is polled with `clock.sleep`, so a scan runs in simulated time.
"""

from __future__ import annotations

import asyncio
import math
import threading
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from ophyd_async.core import (
    AsyncStatus,
    DeviceConnector,
    StandardReadable,
    StandardReadableFormat,
    soft_signal_r_and_setter,
)

from rig.protocols import RigError

RADIANCE_UNIT = "full-scale units / s at unit gain"


class RigHandle:
    """The rig of a config, built on first `open()`, driven from one worker thread."""

    def __init__(self, cfg: Any) -> None:
        self.cfg = cfg
        self.rig: Any = None
        self._executor: ThreadPoolExecutor | None = None
        self._open_lock = threading.Lock()
        self._closed = False

    async def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Run fn(*args) on the rig's worker thread."""
        if self._executor is None:
            raise RigError("gonio.bluesky: the rig is not connected (run ensure_connected first)",
                           kind="port-lost")
        return await asyncio.get_running_loop().run_in_executor(self._executor, fn, *args)

    def _build(self) -> None:
        from gonio.backends import build_rig

        with self._open_lock:
            if self.rig is None:
                self.rig = build_rig(self.cfg)
                try:
                    self.rig.stage.enable(True)
                except BaseException:
                    self.rig.close()
                    self.rig = None
                    raise

    async def open(self) -> None:
        """Build the rig (idempotent) and switch the torque on."""
        if self._closed:
            raise RigError("gonio.bluesky: the devices were closed", kind="port-lost")
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gonio-rig")
        await self.call(self._build)

    def close(self) -> None:
        """Torque off, camera released, worker thread ended; idempotent."""
        self._closed = True
        executor, self._executor = self._executor, None
        if executor is not None:
            if self.rig is not None:
                executor.submit(self.rig.close).result()
            executor.shutdown(wait=True)
        self.rig = None


class RigConnector(DeviceConnector):
    """Connecting a device (not mocked) builds the shared rig first, then refreshes the device."""

    def __init__(self, handle: RigHandle) -> None:
        self.handle = handle

    async def connect_real(self, device: Any, timeout: float, force_reconnect: bool) -> None:
        """Open the rig, connect the soft signals, read the first values."""
        await self.handle.open()
        await super().connect_real(device, timeout, force_reconnect)
        await device.refresh()


class GonioStage(StandardReadable):
    """The rotation stage as a bluesky Movable (module docstring)."""

    def __init__(self, handle: RigHandle, name: str = "stage") -> None:
        self._handle = handle
        plan = handle.cfg.plan
        self._tolerance = float(plan.tolerance_deg)
        self._settle_s = float(plan.settle_s)
        self._poll_s = float(plan.poll_s)
        self._timeout_factor = float(plan.move_timeout_factor)
        self._timeout_margin = float(plan.move_timeout_margin_s)
        with self.add_children_as_readables(StandardReadableFormat.HINTED_SIGNAL):
            self.readback, self._set_readback = soft_signal_r_and_setter(float, 0.0, units="deg")
        with self.add_children_as_readables(StandardReadableFormat.CONFIG_SIGNAL):
            self.velocity, self._set_velocity = soft_signal_r_and_setter(float, 0.0, units="deg/s")
        self.setpoint, self._set_setpoint = soft_signal_r_and_setter(float, 0.0, units="deg")
        super().__init__(name=name, connector=RigConnector(handle))

    async def refresh(self) -> None:
        """Read the present angle and the profile velocity from the stage."""
        stage = self._handle.rig.stage
        angle, speed = await self._handle.call(lambda: (stage.angle(), stage.max_speed_deg_s()))
        self._set_readback(float(angle))
        self._set_setpoint(float(angle))
        self._set_velocity(float(speed))

    @AsyncStatus.wrap
    async def set(self, value: float) -> None:
        """Move to `value` deg and wait until settled (module docstring)."""
        target = float(value)
        if not math.isfinite(target):
            raise RigError(f"stage: target {value!r} is not a finite angle", kind="out-of-range")
        rig = self._handle.rig
        stage, clock = rig.stage, rig.clock
        start = await self._handle.call(stage.angle)
        await self._handle.call(stage.move_to, target)
        self._set_setpoint(target)
        speed = await self._handle.call(stage.max_speed_deg_s)
        limit = self._timeout_factor * abs(target - start) / max(speed, 1e-9) + self._timeout_margin
        t0 = await self._handle.call(clock.now)
        while True:
            moving, angle, now = await self._handle.call(
                lambda: (stage.is_moving(), stage.angle(), clock.now())
            )
            self._set_readback(float(angle))
            if not moving and abs(angle - target) <= self._tolerance:
                break
            if now - t0 > limit:
                raise RigError(
                    f"stage: not settled at {target:g} deg within {limit:.1f} s (at {angle:.3f} deg, "
                    f"moving={moving})", kind="stall",
                )
            await self._handle.call(clock.sleep, self._poll_s)
        if self._settle_s > 0:
            await self._handle.call(clock.sleep, self._settle_s)
            self._set_readback(float(await self._handle.call(stage.angle)))

    async def stop(self, success: bool = True) -> None:
        """Stop where the stage is: command its present angle."""
        stage = self._handle.rig.stage
        angle = await self._handle.call(stage.angle)
        await self._handle.call(stage.move_to, angle)
        self._set_setpoint(float(angle))

    def close(self) -> None:
        """Close the shared rig (torque off, camera released)."""
        self._handle.close()


class GonioCamera(StandardReadable):
    """The camera as a bluesky detector: trigger captures, read gives the window mean and the frame."""

    def __init__(self, handle: RigHandle, name: str = "camera") -> None:
        self._handle = handle
        with self.add_children_as_readables(StandardReadableFormat.HINTED_SIGNAL):
            self.mean, self._set_mean = soft_signal_r_and_setter(float, 0.0, units=RADIANCE_UNIT)
        with self.add_children_as_readables(StandardReadableFormat.UNCACHED_SIGNAL):
            self.stderr, self._set_stderr = soft_signal_r_and_setter(float, 0.0, units=RADIANCE_UNIT)
            self.valid, self._set_valid = soft_signal_r_and_setter(bool, False)
            self.saturated_fraction, self._set_saturated = soft_signal_r_and_setter(float, 0.0)
            self.frame, self._set_frame = soft_signal_r_and_setter(np.ndarray)
        with self.add_children_as_readables(StandardReadableFormat.CONFIG_SIGNAL):
            self.exposure_s, self._set_exposure = soft_signal_r_and_setter(float, 0.0, units="s")
            self.gain, self._set_gain = soft_signal_r_and_setter(float, 0.0)
        super().__init__(name=name, connector=RigConnector(handle))

    async def refresh(self) -> None:
        """Apply the config's exposure and gain to the camera and show them."""
        cc = self._handle.cfg.camera
        exposure, gain = getattr(cc, "exposure_s", None), getattr(cc, "gain", None)
        if exposure is not None and gain is not None:
            if cc.backend != "replay":
                await self._handle.call(self._handle.rig.camera.configure, float(exposure), float(gain))
            self._set_exposure(float(exposure))
            self._set_gain(float(gain))

    def _capture(self) -> tuple[Any, Any]:
        from gonio.live.view import measure_frame

        rig = self._handle.rig
        frame = rig.camera.capture()
        angle = float(rig.stage.angle())
        return frame, measure_frame(frame.pixels, frame.meta, angle, self._handle.cfg.analysis)

    @AsyncStatus.wrap
    async def trigger(self) -> None:
        """Capture one frame and measure its window."""
        frame, measured = await self._handle.call(self._capture)
        r = measured.state["radiance"]
        self._set_mean(float(r["mean"]))
        self._set_stderr(float(r["stderr"]))
        self._set_valid(bool(r["valid"]))
        self._set_saturated(float(measured.state["saturated_fraction"]))
        self._set_frame(np.asarray(frame.pixels))
        self._set_exposure(float(measured.state["exposure_s"]))
        self._set_gain(float(measured.state["gain"]))

    def close(self) -> None:
        """Close the shared rig (torque off, camera released)."""
        self._handle.close()


def make_devices(config_path: str | Path, overrides: Iterable[str] = ()) -> tuple[GonioStage, GonioCamera]:
    """(stage, camera) ophyd-async devices on the rig of a goniorig config (module docstring);
    nothing is opened until they connect. Bad config: ConfigError (a ValueError) with one line."""
    from gonio.config import load_config

    handle = RigHandle(load_config(config_path, list(overrides)))
    return GonioStage(handle), GonioCamera(handle)

"""The simulated camera: renders the scene at the sample angle of the moment and encodes the file.

`SimCamera` implements `rig.protocols.Camera`. A capture reads the angle from `angle_source` at the
start and at the end of the exposure, advances the shared clock by the exposure time
(`clock.sleep(exposure_s)`), renders at the mean of the two angles (a frame taken while the stage
still moves shows it at its mid-exposure position), runs the sensor model and encodes the file.

Determinism: the noise of frame k is seeded by (scene.seed, k), where k counts capture attempts
from 0 (dropped frames included), or, once the runner named the planned frame with
`frame_key(step, repeat)`, by (scene.seed, step, repeat, n-th capture of it); faults are drawn
from their own generator seeded by faults.seed. The same scene, seed and sequence of angles
give byte-identical payloads.

Faults (probabilities per capture, `SimCameraConfig.faults`), drawn in this order:
- dropped_frame: raises RigError(kind="dropped-frame", transient=True) after the exposure;
- black_frame: the light is missing (a frame with zero radiance: black level, dark signal, noise);
- stale_frame: the previously delivered frame again, byte for byte (flush() does not cure it: the
  worst kind of driver; the runner must notice the unchanged payload or the wrong angle).
`fault_log` records (frame index, kind) for the reliability tests; frames carry no fault marker.

Targets (`set_target`, the runner's and `gonio calibrate`'s duck-typed hook): "sample" (default);
"reference": the white standard of `scene.reference` (a Lambertian panel of reflectance R in the
sample's place, so its radiance is E R cos(theta_i), eq. G2 with the Lambert model); "flat": a
uniform diffuser filling the frame (E * flat_reflectance everywhere, before vignetting and PRNU).
The sensor's tone curve (`scene.sensor.response`) is applied by the encoder (sim.sensor.tone_table).
Lamp drift (`scene.light.drift_per_min`): every lit target's radiance is scaled by
1 + drift_per_min * t / 60 at the clock time t of mid-exposure.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from analysis.models.geometry import COLOCATED, RigGeometry
from rig.protocols import Clock, Frame, RigError
from sim.config import SceneConfig, SimCameraConfig
from sim.encode import encode_frame
from sim.render import Radiance, Renderer
from sim.scene import frame_geometry
from sim.sensor import Sensor, tone_table

MAX_EXPOSURE_S = 60.0
MAX_GAIN = 64.0
_FAULT_STREAM = 0xFA17


class SimCamera:
    """A camera rendering `scene` at `angle_source()` degrees; exposure advances `clock`."""

    def __init__(
        self,
        scene: SceneConfig,
        cfg: SimCameraConfig,
        angle_source: Callable[[], float],
        clock: Clock,
        rig: RigGeometry = COLOCATED,
    ) -> None:
        """`rig`: where light and camera are (the config's top-level [geometry])."""
        self.scene = scene
        self.rig = rig
        self.cfg = cfg
        self.angle_source = angle_source
        self.clock = clock
        self.renderer = Renderer(scene, rig)
        self.sensor = Sensor(scene.sensor, scene.seed)
        self.exposure_s = float(cfg.exposure_s)
        self.gain = float(cfg.gain)
        self.frame_index = 0
        self.fault_log: list[tuple[int, str]] = []
        self._faults = np.random.default_rng([cfg.faults.seed & 0xFFFFFFFF, _FAULT_STREAM])
        self._last: Frame | None = None
        self._closed = False
        self._key: tuple[int, int] | None = None
        self._key_captures: dict[tuple[int, int], int] = {}
        self.light_on = True
        self.target = "sample"
        self._reference_renderer: Renderer | None = None
        self.tone, self.transfer = _tone(scene)

    def set_target(self, name: str) -> None:
        """What is in view: "sample", "reference" (the white standard) or "flat" (uniform diffuser)."""
        if name not in ("sample", "reference", "flat"):
            raise RigError(f"sim camera: unknown target {name!r}", kind="invalid-config")
        if name != "sample" and self.scene.reference is None:
            raise RigError(
                f"sim camera: target {name!r} needs a [scene.reference] section (the simulated standard)",
                kind="invalid-config",
            )
        self.target = name

    def _render(self, angle: float) -> Radiance:
        """The radiance of whatever target is in view at stage angle `angle` (deg)."""
        if self.target == "sample":
            return self.renderer.radiance(angle)
        ref = self.scene.reference
        assert ref is not None
        if self.target == "flat":
            level = self.scene.light.electrons_per_s * ref.flat_reflectance
            return Radiance(self.sensor.shape, level, 0, 0, None, frame_geometry(self.scene, angle))
        if self._reference_renderer is None:
            white = self.scene.model_copy(
                update={
                    "sample": self.scene.sample.model_copy(update={"albedo": ref.reflectance}),
                    "material": self.scene.material.model_construct(model="lambert", params={}),
                    "texture": self.scene.texture.model_construct(kind="none", slope_map="none"),
                }
            )
            self._reference_renderer = Renderer(white)
        return self._reference_renderer.radiance(angle)

    def configure(self, exposure_s: float, gain: float) -> None:
        """Set exposure (s) and linear gain; RigError(kind="out-of-range") if the sensor refuses."""
        if not (math.isfinite(exposure_s) and 0.0 < exposure_s <= MAX_EXPOSURE_S):
            raise RigError(
                f"sim camera: exposure {exposure_s!r} s outside (0, {MAX_EXPOSURE_S}] s", kind="out-of-range"
            )
        if not (math.isfinite(gain) and 0.0 < gain <= MAX_GAIN):
            raise RigError(f"sim camera: gain {gain!r} outside (0, {MAX_GAIN}]", kind="out-of-range")
        self.exposure_s, self.gain = float(exposure_s), float(gain)

    def set_light(self, on: bool) -> None:
        """Switch the collimated source on or off (dark frames: sensor offset, dark signal, noise)."""
        self.light_on = bool(on)

    def flush(self) -> None:
        """Nothing is buffered in the simulation (a stale-frame fault ignores flushes on purpose)."""

    def frame_key(self, step: int, repeat: int) -> None:
        """The runner's hook: the next captures are of planned frame (step, repeat).

        From then on the temporal noise of a capture is seeded by (scene.seed, step, repeat, n), n
        counting the captures of that planned frame, instead of by the global capture count: a
        resumed session then holds the same bytes as an uninterrupted one.
        """
        self._key = (int(step), int(repeat))

    def _noise_index(self, index: int) -> int:
        if self._key is None:
            return index
        n = self._key_captures.get(self._key, 0)
        self._key_captures[self._key] = n + 1
        step, repeat = self._key
        return (1 << 48) + (step << 28) + (repeat << 12) + min(n, 4095)

    def capture(self) -> Frame:
        """Expose, render, digitise and encode one frame (see the module docstring)."""
        if self._closed:
            raise RigError("sim camera: capture after close", kind="port-lost")
        index = self.frame_index
        self.frame_index += 1
        noise_index = self._noise_index(index)
        f = self.cfg.faults
        draws = self._faults.random(3)
        t_start = self.clock.now()
        a0 = float(self.angle_source())
        self.clock.sleep(self.exposure_s)
        a1 = float(self.angle_source())
        if draws[0] < f.dropped_frame:
            self.fault_log.append((index, "dropped-frame"))
            raise RigError(f"sim camera: frame {index} dropped", kind="dropped-frame", transient=True)
        if draws[2] < f.stale_frame and self._last is not None:
            self.fault_log.append((index, "stale-frame"))
            last = self._last
            return Frame(last.payload, last.suffix, last.pixels.copy(), dict(last.meta))
        angle = 0.5 * (a0 + a1)
        if draws[1] < f.black_frame or not self.light_on:
            if self.light_on:
                self.fault_log.append((index, "black-frame"))
            geom = frame_geometry(self.scene, angle, self.rig)
            radiance = Radiance(self.sensor.shape, 0.0, 0, 0, None, geom)
        else:
            radiance = self._drifted(self._render(angle), t_start + 0.5 * self.exposure_s)
        dn = self.sensor.expose(radiance, self.exposure_s, self.gain, noise_index)
        s = self.scene.sensor
        payload, suffix, pixels, meta = encode_frame(
            dn, s.output, s.bit_depth, s.black_level, s.cfa_pattern, s.png_compression,
            self.tone, self.transfer,
        )
        meta.update(
            {
                "exposure_s": self.exposure_s,
                "gain": self.gain,
                "true_angle_deg": angle,
                "true_angle_span_deg": [a0, a1],
                "frame_index": index,
                "t_start": t_start,
                "camera": "sim",
                "light": self.light_on,
                **({"target": self.target} if self.target != "sample" else {}),
                "saturation_level": self._saturation_level(meta),
            }
        )
        frame = Frame(payload, suffix, pixels, meta)
        self._last = dataclasses.replace(frame, meta=dict(meta))
        return frame

    def _drifted(self, radiance: Radiance, t: float) -> Radiance:
        """The radiance scaled by the lamp's drift at session time t (s): 1 + drift_per_min t / 60."""
        rate = self.scene.light.drift_per_min
        if rate == 0.0:
            return radiance
        f = max(0.0, 1.0 + rate * t / 60.0)
        patch = None if radiance.patch is None else (radiance.patch * np.float32(f)).astype(np.float32)
        return dataclasses.replace(radiance, background=radiance.background * f, patch=patch)

    def _saturation_level(self, meta: dict[str, Any]) -> int:
        """Lowest code a saturated pixel can show in this file (full well or ADC, whichever first).

        Saturated pixels read black + G * full_well + G * DSNU (eq. N3), so the level is taken
        4 DSNU standard deviations below the full-well code, and never above white_level.
        """
        s = self.scene.sensor
        g = self.gain / s.gain_e_per_dn
        white = 2**s.bit_depth - 1
        dn = min(white, int(math.floor(s.black_level + g * (s.full_well_e - 4.0 * s.dsnu_e))))
        if self.tone is not None and meta["pixel_format"] in ("srgb8", "encoded16"):
            return int(self.tone[max(dn, 0)])
        if meta["pixel_format"] == "srgb8":
            from sim.encode import srgb_table

            return int(srgb_table(s.black_level, white, white)[max(dn, 0)])
        return dn

    def identity(self) -> dict[str, Any]:
        """What the session's start record says about this camera."""
        s, g = self.scene.sensor, self.scene.geometry
        return {
            "model": "goniorig simulated camera",
            "resolution": [s.width, s.height],
            "bit_depth": s.bit_depth,
            "output": s.output,
            "projection": g.projection,
            "rig": self.rig.rig,
            "camera_angle_deg": self.rig.camera_angle_deg,
            "mm_per_px": g.mm_per_px,
            **({"transfer": self.transfer} if s.response is not None else {}),
            **({"vignetting": s.vignetting} if s.vignetting > 0 else {}),
        }

    def close(self) -> None:
        """Release the camera (idempotent)."""
        self._closed = True


def _tone(scene: SceneConfig) -> tuple[np.ndarray | None, str]:
    """(DN -> code table, transfer name) of the sensor's tone curve; (None, ...) for the format's
    own curve (sRGB for png8, linear for 16-bit files: the bytes of a camera without `response`)."""
    s = scene.sensor
    r = s.response
    name = r if isinstance(r, str) else ("gamma" if hasattr(r, "gamma") else "curve")
    if s.output == "dng" or r is None:
        return None, "srgb" if s.output == "png8" else "linear"
    if s.output == "png8":
        return (None, "srgb") if r == "srgb" else (tone_table(r, s.bit_depth, s.black_level, 8), str(name))
    if r == "linear":
        return None, "linear"
    return tone_table(r, s.bit_depth, s.black_level, 16), str(name)

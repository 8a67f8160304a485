"""Schemas of the simulated parts: the scene (`[scene]`), the simulated stage and camera
(`[stage] backend = "sim"`, `[camera] backend = "sim"`) and the simulated clock (`[sim]`).

Angles in degrees, lengths of the sample in millimetres, roughness lengths in micrometres.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PositiveFloat, PositiveInt, model_validator

MAX_SENSOR_PIXELS = 50_000_000  # a simulated frame beyond this would need gigabytes per array


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SampleConfig(_Strict):
    """The flat sample on the vertical rotation axis."""

    width_mm: PositiveFloat = 60.0
    height_mm: PositiveFloat = 60.0
    albedo: float = Field(0.6, gt=0.0, le=1.0)


class MaterialConfig(_Strict):
    """Ground truth: a model of the registry (analysis.models) and its parameters."""

    model: str = "fresnel-rough"
    params: dict[str, float] = Field(default_factory=lambda: {"slope": 0.63, "n": 1.5})

    @model_validator(mode="after")
    def _known_model(self) -> MaterialConfig:
        from analysis.models import check_params  # the registry is the single source of truth

        check_params(self.model, self.params)
        return self


class TextureConfig(_Strict):
    """Albedo texture of the sample: none, sandpaper grain or a wallpaper pattern (seeded).

    contrast: relative standard deviation of the albedo; scale_mm: grain size (sandpaper) or
    pattern period (wallpaper). slope_map multiplies the material's slope (or sigma) across the
    sample by 1 + amplitude * s(u, v): "gradient" left to right, "patches" a seeded 4 x 4 grid
    (see sim/texture.py; `sim.render.true_slope_map` gives the ground truth).
    """

    kind: Literal["none", "sandpaper", "wallpaper"] = "none"
    contrast: float = Field(0.1, ge=0.0, le=1.0)
    scale_mm: PositiveFloat = 0.5
    slope_map: Literal["none", "gradient", "patches"] = "none"
    slope_map_amplitude: float = Field(0.0, ge=0.0, le=0.9)


class GeometryConfig(_Strict):
    """The picture: how the camera projects the sample (see sim/render.py). Where light and camera
    are is the top-level `[geometry]` section (rig, camera_angle_deg), passed to the simulator as an
    `analysis.models.RigGeometry`.

    orthographic: one model evaluation per frame; pinhole: centre of projection at `distance_mm`
    from the axis, angles per pixel. `mm_per_px` is the pixel pitch on the sample (on the axis).
    """

    projection: Literal["orthographic", "pinhole"] = "orthographic"
    distance_mm: PositiveFloat = 500.0
    mm_per_px: PositiveFloat = 0.1


class GammaResponse(_Strict):
    """A power-law tone curve: encoded = linear ** (1 / gamma)."""

    gamma: PositiveFloat


class CurveResponse(_Strict):
    """A tabulated tone curve: encoded output in [0, 1] at evenly spaced linear inputs 0 .. 1
    (piecewise linear in between); at least 2 values, strictly increasing."""

    curve: list[float]

    @model_validator(mode="after")
    def _increasing(self) -> CurveResponse:
        c = self.curve
        if len(c) < 2:
            raise ValueError(f"response.curve needs at least 2 values (got {len(c)})")
        bad = [i for i, v in enumerate(c) if not (math.isfinite(v) and 0.0 <= v <= 1.0)]
        if bad:
            raise ValueError(f"response.curve[{bad[0]}] = {c[bad[0]]!r} lies outside [0, 1]")
        drop = [i for i in range(1, len(c)) if c[i] <= c[i - 1]]
        if drop:
            i = drop[0]
            raise ValueError(
                f"response.curve must increase: value {i} ({c[i]!r}) is not above "
                f"value {i - 1} ({c[i - 1]!r})"
            )
        return self


Response = Literal["linear", "srgb"] | GammaResponse | CurveResponse


class SensorConfig(_Strict):
    """The camera sensor and the file format it delivers (see sim/sensor.py, sim/encode.py).

    Electrons: full well, read noise, DSNU (fixed offset, rms) in e-; dark current in e-/s; PRNU
    relative (rms); gain_e_per_dn is the conversion at unity camera gain. antialias: "analytic"
    (exact edge coverage) or "supersample" (N x N point samples per pixel, N = supersampling).
    cfa_pattern: the Bayer layout written into DNG output (the scene is grey: all channels alike).
    response: the camera's tone curve from linear signal to encoded output, applied before the
    file's quantisation (sim/sensor.py `tone_table`): "linear", "srgb", {gamma = G} or
    {curve = [...]}; unset = the format's own (sRGB for png8, linear for 16-bit files). It is
    ignored for DNG (RAW is linear). vignetting: relative fall-off of the collected signal at the
    frame corner (cos^4 law, eq. V1 of sim/sensor.py); 0 = none.
    """

    width: PositiveInt = 640
    height: PositiveInt = 480
    bit_depth: Literal[8, 12, 14, 16] = 12
    black_level: int = Field(64, ge=0)
    full_well_e: PositiveFloat = 20000.0
    gain_e_per_dn: PositiveFloat = 5.0
    read_noise_e: float = Field(3.0, ge=0.0)
    dark_current_e_s: float = Field(1.0, ge=0.0)
    prnu: float = Field(0.005, ge=0.0, le=0.2)
    dsnu_e: float = Field(1.0, ge=0.0)
    output: Literal["png8", "png16", "tiff16", "dng"] = "png16"
    antialias: Literal["analytic", "supersample"] = "analytic"
    supersampling: int = Field(4, ge=1, le=64)
    cfa_pattern: Literal["RGGB", "BGGR", "GRBG", "GBRG"] = "RGGB"
    png_compression: int = Field(1, ge=0, le=9)
    response: Response | None = None
    vignetting: float = Field(0.0, ge=0.0, lt=1.0)

    @model_validator(mode="after")
    def _levels(self) -> SensorConfig:
        if self.black_level >= 2**self.bit_depth - 1:
            raise ValueError(f"black_level {self.black_level} must be below 2**bit_depth - 1")
        if self.width * self.height > MAX_SENSOR_PIXELS:
            raise ValueError(
                f"{self.width} x {self.height} pixels exceeds the simulator's {MAX_SENSOR_PIXELS} pixels"
            )
        return self


class LightConfig(_Strict):
    """Collimated source: photo-electrons per pixel per second on a white Lambertian sample at 0 deg.

    drift_per_min: the lamp's output changes linearly with the session clock t (s), by the factor
    1 + drift_per_min * t / 60 (e.g. -0.05: 5 % dimmer after a minute; never below 0), on the
    sample, the white standard, the flat target and the background alike (dark frames unchanged)."""

    electrons_per_s: PositiveFloat = 2.0e5
    background_e_per_s: float = Field(50.0, ge=0.0)
    drift_per_min: float = Field(0.0, ge=-1.0, le=1.0)


class ReferenceConfig(_Strict):
    """A white reflectance standard: a Lambertian panel of reflectance factor `reflectance`, as
    large as the sample and mounted in its place, that a plan's white-reference visit puts in view
    (the camera's `set_target("reference")`). `flat_reflectance` is the frame-filling uniform
    diffuser of `gonio calibrate flat` (`set_target("flat")`)."""

    reflectance: float = Field(0.99, gt=0.0, le=1.0)
    flat_reflectance: float = Field(0.5, gt=0.0, le=1.0)


class SceneConfig(_Strict):
    """A simulated scene; what it leaves out is neither built nor computed."""

    seed: int = 0
    sample: SampleConfig = Field(default_factory=SampleConfig)
    material: MaterialConfig = Field(default_factory=MaterialConfig)
    texture: TextureConfig = Field(default_factory=TextureConfig)
    geometry: GeometryConfig = Field(default_factory=GeometryConfig)
    sensor: SensorConfig = Field(default_factory=SensorConfig)
    light: LightConfig = Field(default_factory=LightConfig)
    reference: ReferenceConfig | None = None


class MotorConfig(_Strict):
    """DC motor, gearbox and Dynamixel-like position controller (SI units)."""

    inductance_h: PositiveFloat = 2.0e-4
    resistance_ohm: PositiveFloat = 8.0
    kt_nm_per_a: PositiveFloat = 0.01
    ke_v_s_per_rad: PositiveFloat = 0.01
    inertia_kg_m2: PositiveFloat = 5.0e-7
    friction_nm_s: float = Field(2.0e-6, ge=0.0)
    gear_ratio: PositiveFloat = 353.5
    backlash_deg: float = Field(0.05, ge=0.0)
    supply_v: PositiveFloat = 12.0
    kp: float = Field(800.0, ge=0.0)
    ki: float = Field(0.0, ge=0.0)
    kd: float = Field(0.0, ge=0.0)
    control_hz: PositiveFloat = 1000.0


class FaultConfig(_Strict):
    """Fault injection for the reliability tests, seeded by `seed`.

    Probabilities are per transaction (one command or query of a stage, one instruction packet
    answered by the pty device) or per frame (camera). The `*_at` lists are triggers: 0-based
    transaction numbers at which the fault happens for certain. Angles are sample angles in degrees.
    """

    no_reply: float = Field(0.0, ge=0.0, le=1.0)
    crc_error: float = Field(0.0, ge=0.0, le=1.0)
    drop_burst: float = Field(0.0, ge=0.0, le=1.0)
    drop_burst_length: int = Field(5, ge=1, le=1000)
    no_reply_at: list[int] = Field(default_factory=list)
    crc_error_at: list[int] = Field(default_factory=list)
    drop_burst_at: list[int] = Field(default_factory=list)
    port_lost_after: int | None = Field(None, ge=0)
    stall_at_deg: float | None = None
    hardware_alert_at_deg: float | None = None
    hardware_alert_kind: Literal["overload", "overheating", "input-voltage"] = "overload"
    position_offset_deg: float = 0.0
    dropped_frame: float = Field(0.0, ge=0.0, le=1.0)
    black_frame: float = Field(0.0, ge=0.0, le=1.0)
    stale_frame: float = Field(0.0, ge=0.0, le=1.0)
    seed: int = 0


class SimStageConfig(_Strict):
    """`[stage] backend = "sim"`: ideal (instant, quantised) or motor dynamics."""

    backend: Literal["sim"] = "sim"
    dynamics: Literal["ideal", "motor"] = "ideal"
    min_deg: float = 0.0
    max_deg: float = 90.0
    profile_velocity_deg_s: PositiveFloat = 60.0
    profile_acceleration_deg_s2: PositiveFloat = 600.0
    motor: MotorConfig = Field(default_factory=MotorConfig)
    faults: FaultConfig = Field(default_factory=FaultConfig)


class SimCameraConfig(_Strict):
    """`[camera] backend = "sim"`: renders the scene at the angle the stage reports."""

    backend: Literal["sim"] = "sim"
    exposure_s: PositiveFloat = 0.01
    gain: PositiveFloat = 1.0
    faults: FaultConfig = Field(default_factory=FaultConfig)


class SimConfig(_Strict):
    """`[sim]`: realtime = false runs on the simulated clock."""

    realtime: bool = False


def scene_summary(scene: SceneConfig) -> dict[str, Any]:
    """Ground truth of a scene, as recorded in sessions and reports."""
    out: dict[str, Any] = {
        "model": scene.material.model,
        "params": dict(scene.material.params),
        "seed": scene.seed,
    }
    if scene.reference is not None:  # absolute truth: sample albedo and the standard's reflectance
        out["albedo"] = scene.sample.albedo
        out["reference_reflectance"] = scene.reference.reflectance
    return out

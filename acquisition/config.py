"""Schemas of `[plan]` and of the replay backends. Angles in degrees, times in seconds."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, PositiveFloat, PositiveInt, model_validator


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ExposureConfig(_Strict):
    """fixed: use the camera's exposure; auto: keep the window mean near target_fraction of full scale."""

    mode: Literal["fixed", "auto"] = "fixed"
    target_fraction: float = Field(0.5, gt=0.0, lt=1.0)
    min_s: PositiveFloat = 1e-5
    max_s: PositiveFloat = 1.0
    max_iterations: int = Field(4, ge=1, le=20)
    tolerance: float = Field(0.1, gt=0.0, lt=1.0)
    saturation_fraction: float = Field(0.01, gt=0.0, le=1.0)

    @model_validator(mode="after")
    def _range(self) -> ExposureConfig:
        if self.max_s < self.min_s:
            raise ValueError(f"max_s ({self.max_s}) must not be below min_s ({self.min_s})")
        return self


class BracketConfig(_Strict):
    """HDR exposure bracket: every frame of a light, reference or white visit is taken at each of
    `stops` (exposure = base * 2**stop, base = the auto-exposure, else `base_s`, else the camera's
    configured exposure)."""

    stops: list[float]
    base_s: PositiveFloat | None = None

    @model_validator(mode="after")
    def _stops(self) -> BracketConfig:
        import math

        if not self.stops:
            raise ValueError("bracket.stops: give at least one stop (e.g. [-2, 0, 2])")
        if any(not math.isfinite(x) or abs(x) > 20 for x in self.stops):
            raise ValueError(f"bracket.stops: every stop must be finite and within +-20 (got {self.stops})")
        if len(set(self.stops)) != len(self.stops):
            raise ValueError(f"bracket.stops: stops must be distinct (got {self.stops})")
        return self


class WhiteReferenceConfig(_Strict):
    """A visit of the white reflectance standard (the camera's `set_target("reference")`) at
    `angle_deg`, after the forward sweep, with `frames` frames (each bracketed when a bracket is on).
    `before`: one more visit before the first angle (and, with a return sweep, one after it), so
    that the analysis can follow the lamp's drift between them; `every` N > 0: also a visit after
    every N light angles (counted across both sweeps)."""

    angle_deg: float = 0.0
    frames: PositiveInt = 4
    before: bool = False
    every: int = Field(0, ge=0)


class PlanConfig(_Strict):
    """A sweep: start..stop (stop included) in `step` increments.

    Runner knobs (see acquisition.runner): a move is settled when the stage is not moving and within
    `tolerance_deg`; the move timeout is `move_timeout_factor * distance / profile velocity +
    settle_s + move_timeout_margin_s`; an unverified angle is re-commanded up to `move_retries`
    times; a transient RigError is retried `io_retries` times (`capture_retries` for a capture) with
    exponential backoff starting at `backoff_s`. `reject_identical` refuses a frame whose bytes equal
    the previous frame (stale buffer), `reject_constant` a frame whose pixels are all equal (black /
    blank); `confirm_black` re-captures (twice) a light frame far darker than the previous one at
    a nearby angle before accepting it (a missing light). `fsync = false` keeps crash safety against
    process death but not against power loss. `reference_every = N` inserts a reference step at
    `reference_angle_deg` after every N angles. `bracket` takes every light, reference and white
    frame at several exposures (HDR); `white_reference` adds a visit of the reflectance standard.
    """

    start: float = 0.0
    stop: float = 90.0
    step: PositiveFloat = 5.0
    frames_per_angle: PositiveInt = 1
    settle_s: float = Field(0.2, ge=0.0)
    tolerance_deg: PositiveFloat = 0.2
    move_retries: int = Field(2, ge=0, le=10)
    exposure: ExposureConfig = Field(default_factory=ExposureConfig)
    dark_frames: int = Field(0, ge=0)
    return_sweep: bool = False
    reference_every: int = Field(0, ge=0)
    reference_angle_deg: float = 0.0
    poll_s: PositiveFloat = 0.01
    move_timeout_factor: float = Field(2.0, ge=1.0)
    move_timeout_margin_s: float = Field(0.5, ge=0.0)
    io_retries: int = Field(3, ge=0, le=20)
    backoff_s: float = Field(0.02, ge=0.0)
    capture_retries: int = Field(3, ge=0, le=20)
    reject_identical: bool = True
    reject_constant: bool = True
    confirm_black: bool = True
    fsync: bool = True
    bracket: BracketConfig | None = None
    white_reference: WhiteReferenceConfig | None = None

    @model_validator(mode="after")
    def _order(self) -> PlanConfig:
        if self.stop < self.start:
            raise ValueError(f"stop ({self.stop}) must not be below start ({self.start})")
        return self


class ReplayStageConfig(_Strict):
    """Serve a recorded session back: the stage moves instantly to the recorded angles."""

    backend: Literal["replay"]
    session: str
    min_deg: float = -360.0
    max_deg: float = 360.0


class ReplayCameraConfig(_Strict):
    """Serve the recorded frames of a session by angle."""

    backend: Literal["replay"]
    session: str

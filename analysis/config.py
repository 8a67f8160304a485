"""Schemas of `[analysis]` (which models to fit, the window, the reference angle, linearisation)
and of the top-level `[geometry]` (where light and camera are), which every rig config carries."""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PositiveFloat,
    PositiveInt,
    field_validator,
    model_validator,
)

if TYPE_CHECKING:
    from analysis.models.geometry import RigGeometry

DEFAULT_MODELS = (
    "lambert",
    "oren-nayar",
    "wolff",
    "wolff-nayar-oren",
    "bk-rough",
    "vh-rough",
    "vh-slight",
    "corrected-bk",
    "vh-series",
    "fresnel-series",
)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class RigGeometryConfig(_Strict):
    """`[geometry]`: rig = "colocated" (light and camera along one direction, the paper's rig),
    "bistatic" (the camera fixed at `camera_angle_deg` from the light, in the plane of incidence) or
    "normal" (the camera on the sample normal, theta_r = 0). Sessions store it in their start
    record; the analysis turns each stage angle into (theta_i, theta_r, phi_r) with it
    (`analysis.models.measurement_angles`), the simulator renders with it."""

    rig: Literal["colocated", "bistatic", "normal"] = "colocated"
    camera_angle_deg: float = Field(0.0, ge=0.0, le=90.0)

    @model_validator(mode="after")
    def _angle_needs_bistatic(self) -> RigGeometryConfig:
        if self.rig != "bistatic" and self.camera_angle_deg != 0.0:
            raise ValueError(
                f"geometry.camera_angle_deg = {self.camera_angle_deg:g} is only used with rig = 'bistatic' "
                f"(rig is {self.rig!r})"
            )
        return self

    def to_geometry(self) -> RigGeometry:
        """The plain `analysis.models.RigGeometry`."""
        from analysis.models.geometry import RigGeometry

        return RigGeometry(self.rig, float(self.camera_angle_deg))


class WindowConfig(_Strict):
    """auto: detect the sample; fixed: x, y, width, height in pixels of the 0 deg frame.

    The fixed window shrinks about its centre column as cos(theta) (the rotation axis is assumed
    to pass through the window's centre). `subwindows` is the grid (n x n) whose block means give
    the texture-aware standard error.
    """

    mode: Literal["auto", "fixed"] = "auto"
    margin_px: int = Field(8, ge=0)
    fixed: tuple[int, int, int, int] | None = None
    min_pixels: PositiveInt = 200
    subwindows: int = Field(4, ge=2, le=32)

    @model_validator(mode="after")
    def _fixed_given(self) -> WindowConfig:
        if self.mode == "fixed" and self.fixed is None:
            raise ValueError("window.mode = 'fixed' needs window.fixed = [x, y, width, height]")
        if self.fixed is not None and (self.fixed[2] <= 0 or self.fixed[3] <= 0):
            raise ValueError(f"window.fixed width and height must be positive (got {list(self.fixed)})")
        return self

    def read_box(self) -> tuple[int, int, int, int] | None:
        """(x0, y0, x1, y1) pixels a fixed window reads, its corner on even pixels so the CFA
        phase and the subwindow grid's rounding (half to even) stay those of the full frame; None
        for an automatic window (the whole frame is read)."""
        if self.mode != "fixed" or self.fixed is None:
            return None
        x, y, w, h = self.fixed
        return x // 2 * 2, y // 2 * 2, x + w, y + h


class FitConfig(_Strict):
    """Least-squares settings: tolerance (ftol = xtol = gtol), model-evaluation budget per start
    (a Jacobian costs one evaluation per parameter), multi-start count, identifiability limit.

    error_model: "measured" weights each angle by its window standard error alone; "misfit" adds
    a relative and an absolute misfit term estimated per model by maximum likelihood
    (analysis.fitting.misfit: sd^2 = se^2 + (rel yhat)^2 + abs^2), so that a model of the wrong
    shape gets a fair fit instead of one pulled onto the tiny grazing-angle values, its intervals
    include the misfit, and the models are ranked by the likelihood's AIC; "auto" (default) keeps
    the measured errors for a model that passes the chi^2 goodness-of-fit test at p >= 1e-3 and
    uses "misfit" for one that is rejected, ranking all by the likelihood's AIC."""

    error_model: Literal["auto", "measured", "misfit"] = "auto"
    tolerance: PositiveFloat = 1e-10
    max_evaluations: PositiveInt = 1000
    multistart: int = Field(4, ge=1, le=32)
    correlation_limit: float = Field(0.995, gt=0.0, lt=1.0)


class WhiteStandardConfig(_Strict):
    """The white reflectance standard of the plan's white-reference visit: its certified
    reflectance factor (0..1] and that value's standard uncertainty (analysis.radiometry.white).
    drift: "interpolate" follows the lamp between several white visits (eq. W3); "none" uses
    their mean at every angle."""

    reflectance: float = Field(gt=0.0, le=1.0)
    uncertainty: float = Field(0.0, ge=0.0, lt=1.0)
    drift: Literal["interpolate", "none"] = "interpolate"


class AnalysisConfig(_Strict):
    """What `gonio analyze` computes; nothing that is not listed is fitted.

    response: how 8-bit gamma frames ("srgb8") are linearised: the sRGB curve, identity, a power
    law (`gamma`), a 256-entry lookup table (`response_lut`, code -> linear value in [0, 1]) or
    "file:PATH", a response file of `gonio calibrate response` (analysis.radiometry.response).
    flat: "file:PATH" of `gonio calibrate flat`: every frame is divided by it. white_reference:
    the reflectance standard a white-reference visit shows (absolute reflectance factor).
    wavelength_um: the light's wavelength, held fixed in every model that has a `wavelength`
    parameter (only k*sigma and k*T are identifiable, so it cannot be fitted).
    fixed_params: further parameters held fixed, by name, in every model that has them.
    black_fraction: largest tolerated fraction of window pixels clipped at the sensor floor.
    drift: "auto" corrects light-source drift from repeated references / a return sweep when the
    session has them; "none" never does.
    """

    models: list[str] = Field(default_factory=lambda: list(DEFAULT_MODELS))
    reference_angle_deg: float = 0.0
    window: WindowConfig = Field(default_factory=WindowConfig)
    response: Literal["srgb", "linear", "gamma", "lut"] | str = "srgb"
    gamma: PositiveFloat = 2.2
    response_lut: list[float] | None = None
    flat: str | None = None
    white_reference: WhiteStandardConfig | None = None
    saturation_fraction: float = Field(0.001, ge=0.0, le=1.0)
    black_fraction: float = Field(0.01, ge=0.0, le=1.0)
    wavelength_um: PositiveFloat = 0.4
    fixed_params: dict[str, float] = Field(default_factory=dict)
    drift: Literal["auto", "none"] = "auto"
    fit: FitConfig = Field(default_factory=FitConfig)

    @field_validator("models")
    @classmethod
    def _known_models(cls, models: list[str]) -> list[str]:
        from analysis.models import resolve  # the registry is the single source of truth

        for name in models:
            resolve(name)  # ValueError with "did you mean" for an unknown name
        return models

    @field_validator("fixed_params")
    @classmethod
    def _known_params(cls, params: dict[str, float]) -> dict[str, float]:
        import difflib

        from analysis.models import REGISTRY

        known = sorted({p for spec in REGISTRY.values() for p in spec.param_names})
        for key in params:
            if key not in known:
                close = difflib.get_close_matches(key, known, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ValueError(f"no model has a parameter {key!r}{hint}; parameters: {', '.join(known)}")
        return params

    def fixed_parameters(self) -> dict[str, float]:
        """Parameters held fixed in every model that has them: wavelength plus `fixed_params`."""
        fixed = {k: float(v) for k, v in self.fixed_params.items()}
        return {"wavelength": float(self.wavelength_um), **fixed}

    @field_validator("response")
    @classmethod
    def _response_value(cls, value: str) -> str:
        if value in ("srgb", "linear", "gamma", "lut") or (value.startswith("file:") and value[5:].strip()):
            return value
        raise ValueError(f"expected srgb, linear, gamma, lut or 'file:PATH' (got {value!r})")

    @field_validator("flat")
    @classmethod
    def _flat_value(cls, value: str | None) -> str | None:
        if value is None or (value.startswith("file:") and value[5:].strip()):
            return value
        raise ValueError(f"expected 'file:PATH' of a flat-field file (got {value!r})")

    @model_validator(mode="after")
    def _lut(self) -> AnalysisConfig:
        if self.response == "lut":
            if self.response_lut is None or len(self.response_lut) != 256:
                n = 0 if self.response_lut is None else len(self.response_lut)
                raise ValueError(f"response = 'lut' needs response_lut with 256 values (got {n})")
        return self

"""Load a rig/scene TOML file, apply `--set dotted.key=value` overrides and validate it.

Every section's schema is owned by the package that uses it (sim.config, rig.config,
acquisition.config, analysis.config); this module only assembles them and turns validation
failures into one-line `ConfigError`s naming the file, the key and the reason. `ConfigError` and
the `--set` overrides live in `gonio.overrides` (no schema imported) and are re-exported here.
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
import types
import typing
from collections.abc import Iterable
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from acquisition.config import PlanConfig, ReplayCameraConfig, ReplayStageConfig
from analysis.config import AnalysisConfig, RigGeometryConfig
from gonio.overrides import ConfigError, apply_overrides, one_line, parse_override, set_key  # noqa: F401 (re-exported)
from rig.config import DynamixelStageConfig, OpenCVCameraConfig, RawFolderCameraConfig
from sim.config import SceneConfig, SimCameraConfig, SimConfig, SimStageConfig

StageConfig = Annotated[
    SimStageConfig | DynamixelStageConfig | ReplayStageConfig, Field(discriminator="backend")
]
CameraConfig = Annotated[
    SimCameraConfig | OpenCVCameraConfig | RawFolderCameraConfig | ReplayCameraConfig,
    Field(discriminator="backend"),
]


MAX_PLANNED_FRAMES = 100_000


class RootConfig(BaseModel):
    """The whole resolved configuration of a run."""

    model_config = ConfigDict(extra="forbid")

    geometry: RigGeometryConfig = Field(default_factory=RigGeometryConfig)
    scene: SceneConfig | None = None
    stage: StageConfig = Field(default_factory=SimStageConfig)
    camera: CameraConfig = Field(default_factory=SimCameraConfig)
    plan: PlanConfig = Field(default_factory=PlanConfig)
    sim: SimConfig = Field(default_factory=SimConfig)
    analysis: AnalysisConfig = Field(default_factory=AnalysisConfig)

    @model_validator(mode="after")
    def _cross_checks(self) -> RootConfig:
        if self.camera.backend == "sim" and self.scene is None:
            raise ValueError("camera.backend = 'sim' needs a [scene] section")
        lo, hi = self.stage.min_deg, self.stage.max_deg
        for key in ("start", "stop"):
            value = getattr(self.plan, key)
            if not lo <= value <= hi:
                raise ValueError(f"plan.{key} = {value} lies outside the stage limits [{lo}, {hi}] deg")
        plan = self.plan
        angles = math.floor((plan.stop - plan.start) / plan.step + 1e-9) + 2
        per_frame = len(plan.bracket.stops) if plan.bracket is not None else 1
        sweeps = 2 if plan.return_sweep else 1
        frames = angles * plan.frames_per_angle * per_frame * sweeps + plan.dark_frames
        if plan.reference_every:
            frames += frames // plan.reference_every
        if frames > MAX_PLANNED_FRAMES:
            raise ValueError(
                f"plan.step = {plan.step:g} deg plans about {frames} frames from {plan.start:g} to "
                f"{plan.stop:g} deg (at most {MAX_PLANNED_FRAMES})"
            )
        return self


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file, raising ConfigError (one line) when it is missing or malformed."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        key = _key_at_error(text, str(exc))
        where = f"{key}: " if key else ""
        raise ConfigError(f"{path}: {where}malformed TOML: {exc}") from None


def _key_at_error(text: str, message: str) -> str | None:
    """The dotted key on the line a TOML error points at ("(at line N, column M)"), if any."""
    m = re.search(r"at line (\d+)", message)
    if not m:
        return None
    lines = text.splitlines()
    n = int(m.group(1))
    if not 1 <= n <= len(lines):
        return None
    table = ""
    for line in lines[: n - 1]:
        h = re.match(r"\s*\[\[?\s*([A-Za-z0-9_.\-\s\"']+?)\s*\]\]?\s*(#.*)?$", line)
        if h:
            table = re.sub(r"\s+", "", h.group(1)).replace('"', "").replace("'", "")
    k = re.match(r"\s*([A-Za-z0-9_\-.\"']+)\s*=", lines[n - 1])
    if not k:
        return None
    key = k.group(1).replace('"', "").replace("'", "")
    return f"{table}.{key}" if table else key


def validate_config(data: dict[str, Any], source: str = "<config>") -> RootConfig:
    """Validate a plain dict into a RootConfig; the first problem becomes a ConfigError."""
    bad = _first_non_finite(data)
    if bad is not None:
        raise ConfigError(f"{source}: {bad[0]}: not a finite number (got {bad[1]!r})")
    moved = _moved_geometry_key(data)
    if moved is not None:
        raise ConfigError(
            f"{source}: scene.geometry.{moved}: moved to the top-level [geometry] section "
            f"(write geometry.{moved}; scene.geometry keeps projection, distance_mm, mm_per_px)"
        )
    try:
        return RootConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{source}: {_describe(exc)}") from None


def _moved_geometry_key(data: dict[str, Any]) -> str | None:
    """'rig' or 'camera_angle_deg' when a config still sets them under scene.geometry (before the
    top-level [geometry] section existed), else None."""
    scene = data.get("scene")
    geo = scene.get("geometry") if isinstance(scene, dict) else None
    if isinstance(geo, dict):
        for key in ("rig", "camera_angle_deg"):
            if key in geo:
                return key
    return None


def _first_non_finite(data: Any, key: str = "") -> tuple[str, float] | None:
    """(dotted key, value) of the first NaN or infinity in a parsed config (TOML allows nan, inf)."""
    if isinstance(data, float) and not math.isfinite(data):
        return key, data
    if isinstance(data, dict):
        items = ((f"{key}.{k}" if key else str(k), v) for k, v in data.items())
    elif isinstance(data, list):
        items = ((f"{key}[{i}]", v) for i, v in enumerate(data))
    else:
        return None
    for sub, value in items:
        found = _first_non_finite(value, sub)
        if found is not None:
            return found
    return None


def load_config(path: str | Path, overrides: Iterable[str] = ()) -> RootConfig:
    """Read, override and validate a configuration file."""
    data = apply_overrides(read_toml(path), overrides)
    return validate_config(data, str(path))


def _describe(exc: ValidationError) -> str:
    err = exc.errors(include_url=False)[0]
    loc = [str(p) for p in err["loc"]]
    key, fields = _key_and_siblings(loc)
    if err["type"] == "extra_forbidden":
        hint = did_you_mean(loc[-1], fields)
        suggestion = f"; did you mean '{hint}'?" if hint else ""
        return f"{key}: unknown key{suggestion}"
    if err["type"] == "union_tag_invalid":
        tag = str(err["ctx"]["tag"])
        expected = [t.strip(" '") for t in str(err["ctx"]["expected_tags"]).split(",")]
        hint = did_you_mean(tag, expected)
        suggestion = f"; did you mean '{hint}'?" if hint else ""
        return f"{key}.backend: unknown backend '{tag}'{suggestion} (expected one of {', '.join(expected)})"
    if err["type"] == "union_tag_not_found":
        return f"{key}.backend: missing (every [{key}] table names its backend)"
    msg = err["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    if "input" in err and err["type"] not in ("missing",) and not isinstance(err["input"], dict):
        msg = f"{msg} (got {err['input']!r})"
    return f"{key}: {msg}" if key else msg


def did_you_mean(word: str, candidates: Iterable[str]) -> str | None:
    """The closest candidate by optimal-string-alignment distance (a transposition costs 1), if close."""
    best, best_d = None, max(2, len(word) // 3) + 1
    for cand in sorted(candidates):
        d = _osa_distance(word.lower(), cand.lower())
        if d < best_d:
            best, best_d = cand, d
    if best is None:
        close = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.75)
        best = close[0] if close else None
    return best


def _osa_distance(a: str, b: str) -> int:
    d = [[0] * (len(b) + 1) for _ in range(len(a) + 1)]
    for i in range(len(a) + 1):
        d[i][0] = i
    for j in range(len(b) + 1):
        d[0][j] = j
    for i in range(1, len(a) + 1):
        for j in range(1, len(b) + 1):
            cost = a[i - 1] != b[j - 1]
            d[i][j] = min(d[i - 1][j] + 1, d[i][j - 1] + 1, d[i - 1][j - 1] + cost)
            if i > 1 and j > 1 and a[i - 1] == b[j - 2] and a[i - 2] == b[j - 1]:
                d[i][j] = min(d[i][j], d[i - 2][j - 2] + 1)
    return d[len(a)][len(b)]


def _key_and_siblings(loc: list[str]) -> tuple[str, list[str]]:
    """Dotted user key for a pydantic loc (dropping union tags) and the valid names beside it."""
    model: Any = RootConfig
    names: list[str] = []
    siblings: list[str] = list(RootConfig.model_fields)
    for part in loc:
        if model is None:
            names.append(part)
            continue
        members = _models_in(model)
        tagged = [m for m in members if _tag(m) == part]
        if tagged:  # a discriminator tag in the loc: step into that member, not a user key
            model = tagged[0]
            continue
        owner = next((m for m in members if part in m.model_fields), None)
        siblings = sorted({f for m in members for f in m.model_fields})
        names.append(part)
        model = owner.model_fields[part].annotation if owner else None
    return ".".join(names), siblings


def _models_in(annotation: Any) -> list[type[BaseModel]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType, Annotated):
        return [m for a in typing.get_args(annotation) for m in _models_in(a)]
    return []


def _tag(model: type[BaseModel]) -> str | None:
    field = model.model_fields.get("backend")
    if field is None or typing.get_origin(field.annotation) is not Literal:
        return None
    return typing.get_args(field.annotation)[0]

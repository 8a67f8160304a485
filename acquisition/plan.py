"""Plans as data: the list of frames to capture, computed before anything moves.

A plan is a list of `Step`s; one `Step` is one planned frame, identified by (`step`, `repeat`):
`step` numbers the stage visits (one move each), `repeat` numbers the frames taken at that visit
(0 .. frames_per_angle - 1, or 0 .. dark_frames - 1). Order of the visits:

1. forward sweep: start, start + step, ..., stop (stop always included), kind "light";
2. a reference visit at `reference_angle_deg` (kind "reference") after every `reference_every`
   light angles of either sweep (counted across both), unless that light angle is the reference
   angle itself;
3. with `white_reference`, a visit of the reflectance standard at its angle (kind "white"; with
   `before` also one before step 1 and one after step 4, with `every` N one after every N light
   angles); then `dark_frames` dark frames at the stop angle (kind "dark", no move);
4. optional return sweep stop .. start (kind "light", sweep "return").

`dry_run` checks every angle against the stage limits and estimates the time, so that a plan that
cannot run fails before the stage is even enabled. Angles in degrees, times in seconds.

With `bracket = {stops = [s_0, ..., s_{n-1}]}` a light, reference or white visit of F frames holds
F * n frames: repeat r is taken at exposure base * 2**s_(r mod n) (`Step.exposure_scale`), so the
repeats k n .. k n + n - 1 form the k-th bracket. Dark visits are bracketed the same way (each of
the `dark_frames` frames at every stop): the dark signal grows with the exposure, and an 8-bit
camera that clips at its black level shows it only at the long ones.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

from acquisition.config import PlanConfig

Kind = Literal["light", "dark", "reference", "white"]
Sweep = Literal["forward", "return"]
KINDS = ("light", "dark", "reference", "white")
SWEEPS = ("forward", "return")


@dataclass(frozen=True)
class Step:
    """One planned frame: visit number `step`, frame `repeat` at that visit, commanded angle (deg)."""

    step: int
    angle_deg: float
    kind: Kind
    sweep: Sweep
    repeat: int
    exposure_scale: float = 1.0  # bracket: exposure = base * exposure_scale

    @property
    def key(self) -> tuple[int, int]:
        """(step, repeat): the identity of the frame in a session."""
        return (self.step, self.repeat)

    def to_record(self) -> dict[str, Any]:
        """The step as recorded in the session's start record (exposure_scale only when bracketed)."""
        rec = asdict(self)
        if self.exposure_scale == 1.0:
            del rec["exposure_scale"]
        return rec

    @classmethod
    def from_record(cls, rec: dict[str, Any]) -> Step:
        """Parse a start-record step; ValueError naming the field on bad input."""
        try:
            step, repeat = rec["step"], rec["repeat"]
            angle, kind, sweep = rec["angle_deg"], rec["kind"], rec["sweep"]
        except (KeyError, TypeError) as exc:
            raise ValueError(f"planned step {rec!r}: missing field {exc}") from None
        if not (isinstance(step, int) and isinstance(repeat, int) and step >= 0 and repeat >= 0):
            raise ValueError(f"planned step {rec!r}: step and repeat must be non-negative integers")
        if isinstance(angle, bool) or not isinstance(angle, int | float) or not math.isfinite(angle):
            raise ValueError(f"planned step {rec!r}: angle_deg must be a finite number")
        if kind not in KINDS or sweep not in SWEEPS:
            raise ValueError(f"planned step {rec!r}: unknown kind or sweep")
        scale = rec.get("exposure_scale", 1.0)
        if isinstance(scale, bool) or not isinstance(scale, int | float) or not (0 < scale < math.inf):
            raise ValueError(f"planned step {rec!r}: exposure_scale must be a positive finite number")
        return cls(step=step, angle_deg=float(angle), kind=kind, sweep=sweep, repeat=repeat,
                   exposure_scale=float(scale))


SNAP_FRACTION = 1e-6  # of a step: a smaller remainder is rounding, not a visit


def sweep_angles(start: float, stop: float, step: float) -> list[float]:
    """start, start + step, ... up to stop, with stop always included (deg, rounded to 1e-9).

    A remainder below SNAP_FRACTION of a step (floating-point dust such as 60.00000006) moves the
    last angle onto stop instead of adding a near-duplicate visit; a larger one appends stop."""
    if not (math.isfinite(start) and math.isfinite(stop) and math.isfinite(step)) or step <= 0:
        raise ValueError(f"sweep {start}..{stop} step {step}: need finite values and step > 0")
    n = int(math.floor((stop - start) / step + 1e-9))
    angles = [round(start + k * step, 9) for k in range(n + 1)]
    remainder = stop - angles[-1]
    if remainder <= 1e-9:
        return angles
    if remainder <= SNAP_FRACTION * step and n > 0:  # never move the start itself
        angles[-1] = round(stop, 9)
    else:
        angles.append(round(stop, 9))
    return angles


def build_plan(cfg: PlanConfig) -> list[Step]:
    """The list of planned frames of `cfg` (see the module docstring for the order)."""
    visits: list[tuple[float, Kind, Sweep, int]] = []  # angle, kind, sweep, number of frames
    n = cfg.frames_per_angle
    light_count = 0

    wr = cfg.white_reference

    def white(sweep: Sweep) -> None:
        assert wr is not None
        visits.append((wr.angle_deg, "white", sweep, wr.frames))

    def light(angle: float, sweep: Sweep) -> None:
        nonlocal light_count
        visits.append((angle, "light", sweep, n))
        light_count += 1
        at_reference = abs(angle - cfg.reference_angle_deg) <= 1e-9
        if cfg.reference_every and light_count % cfg.reference_every == 0 and not at_reference:
            visits.append((cfg.reference_angle_deg, "reference", sweep, n))
        if wr is not None and wr.every and light_count % wr.every == 0:
            white(sweep)

    forward = sweep_angles(cfg.start, cfg.stop, cfg.step)
    if wr is not None and wr.before:
        white("forward")
    for angle in forward:
        light(angle, "forward")
    if wr is not None and visits[-1][1] != "white":
        white("forward")
    if cfg.dark_frames:
        visits.append((forward[-1], "dark", "forward", cfg.dark_frames))
    if cfg.return_sweep:
        for angle in reversed(forward):
            light(angle, "return")
        if wr is not None and wr.before and visits[-1][1] != "white":
            white("return")
    scales = [1.0] if cfg.bracket is None else [2.0 ** float(x) for x in cfg.bracket.stops]
    steps = []
    for i, (angle, kind, sweep, count) in enumerate(visits):
        for r in range(count * len(scales)):
            steps.append(Step(i, angle, kind, sweep, r, scales[r % len(scales)]))
    return steps


def visits(steps: Iterable[Step]) -> list[list[Step]]:
    """Group planned frames by visit (`step`), keeping plan order."""
    groups: dict[int, list[Step]] = {}
    for s in steps:
        groups.setdefault(s.step, []).append(s)
    return list(groups.values())


@dataclass(frozen=True)
class DryRun:
    """What a plan will do: counts, travel (deg) and a time estimate (s) at the profile velocity."""

    visits: int
    frames: int
    travel_deg: float
    estimated_s: float
    problems: tuple[str, ...]

    @property
    def ok(self) -> bool:
        """True when the plan can run."""
        return not self.problems


def dry_run(
    steps: Sequence[Step],
    limits: tuple[float, float],
    speed_deg_s: float,
    cfg: PlanConfig,
    exposure_s: float = 0.0,
    start_deg: float | None = None,
    has_light_control: bool = True,
    has_target_control: bool = True,
) -> DryRun:
    """Check every planned angle against `limits` (deg) without moving anything.

    Estimated time = sum over visits of (distance / speed + settle_s) + frames * exposure_s.
    Problems (one line each): angles outside the limits, non-finite angles, dark frames on a
    camera without light control, a white-reference visit on a camera that cannot show the
    standard (no `set_target`), an empty plan.
    """
    lo, hi = limits
    problems: list[str] = []
    if not steps:
        problems.append("plan has no frames")
    for group in visits(steps):
        s = group[0]
        if not math.isfinite(s.angle_deg) or not lo - 1e-9 <= s.angle_deg <= hi + 1e-9:
            problems.append(
                f"plan step {s.step} ({s.kind}, {s.sweep}): angle {s.angle_deg} deg lies outside the "
                f"stage limits [{lo}, {hi}] deg"
            )
        if s.kind == "dark" and not has_light_control:
            problems.append(
                f"plan step {s.step}: dark frames need a camera that can switch the light (set_light); "
                "this camera cannot: set plan.dark_frames = 0"
            )
        if s.kind == "white" and not has_target_control:
            problems.append(
                f"plan step {s.step}: a white-reference visit needs a camera that can put the standard "
                "in view (set_target); this camera cannot: remove plan.white_reference"
            )
    travel = 0.0
    here = start_deg if start_deg is not None else (steps[0].angle_deg if steps else 0.0)
    n_visits = 0
    for group in visits(steps):
        travel += abs(group[0].angle_deg - here)
        here = group[0].angle_deg
        n_visits += 1
    speed = speed_deg_s if speed_deg_s > 0 and math.isfinite(speed_deg_s) else math.inf
    estimate = travel / speed + n_visits * cfg.settle_s + len(steps) * exposure_s
    return DryRun(n_visits, len(steps), travel, estimate, tuple(problems))

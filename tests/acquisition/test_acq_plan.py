"""Plans as data: sweep angles, visit order, references, darks, return sweep, dry run."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acquisition.config import PlanConfig
from acquisition.plan import Step, build_plan, dry_run, sweep_angles, visits


def test_default_plan_is_19_angles_0_to_90():
    steps = build_plan(PlanConfig())
    assert [s.angle_deg for s in steps] == [5.0 * k for k in range(19)]
    assert {s.kind for s in steps} == {"light"} and {s.sweep for s in steps} == {"forward"}
    assert [s.key for s in steps] == [(k, 0) for k in range(19)]


def test_stop_is_included_when_not_a_multiple_of_step():
    assert sweep_angles(0.0, 10.0, 4.0) == [0.0, 4.0, 8.0, 10.0]
    assert sweep_angles(3.0, 3.0, 5.0) == [3.0]


def test_frames_references_darks_and_return_sweep():
    cfg = PlanConfig(start=0, stop=20, step=5, frames_per_angle=2, reference_every=2, dark_frames=3,
                     return_sweep=True)
    steps = build_plan(cfg)
    groups = visits(steps)
    summary = [(g[0].angle_deg, g[0].kind, g[0].sweep, len(g)) for g in groups]
    assert summary == [
        (0, "light", "forward", 2), (5, "light", "forward", 2), (0, "reference", "forward", 2),
        (10, "light", "forward", 2), (15, "light", "forward", 2), (0, "reference", "forward", 2),
        (20, "light", "forward", 2), (20, "dark", "forward", 3),
        (20, "light", "return", 2), (0, "reference", "return", 2), (15, "light", "return", 2),
        (10, "light", "return", 2), (0, "reference", "return", 2), (5, "light", "return", 2),
        (0, "light", "return", 2),
    ]
    assert len({s.key for s in steps}) == len(steps)
    assert [g[0].step for g in groups] == list(range(len(groups)))


def test_step_record_round_trip_and_rejection():
    s = Step(step=3, angle_deg=15.0, kind="light", sweep="forward", repeat=1)
    assert Step.from_record(s.to_record()) == s
    for bad in ({"step": 3}, {**s.to_record(), "angle_deg": float("nan")}, {**s.to_record(), "kind": "x"},
                {**s.to_record(), "step": -1}, {**s.to_record(), "angle_deg": True}):
        with pytest.raises(ValueError, match="planned step"):
            Step.from_record(bad)


def test_dry_run_refuses_angles_outside_the_limits_before_anything_moves():
    cfg = PlanConfig(start=0, stop=90, step=5, reference_every=3, reference_angle_deg=-5.0)
    result = dry_run(build_plan(cfg), (0.0, 90.0), 60.0, cfg)
    assert not result.ok
    assert all("outside the stage limits" in p for p in result.problems)
    assert "-5.0" in result.problems[0]
    ok = dry_run(build_plan(PlanConfig()), (0.0, 90.0), 60.0, PlanConfig(), exposure_s=0.01)
    assert ok.ok and ok.visits == 19 and ok.frames == 19
    assert ok.travel_deg == pytest.approx(90.0)
    assert ok.estimated_s == pytest.approx(90.0 / 60.0 + 19 * 0.2 + 19 * 0.01)


def test_dry_run_refuses_dark_frames_without_light_control():
    cfg = PlanConfig(dark_frames=2)
    result = dry_run(build_plan(cfg), (0.0, 90.0), 60.0, cfg, has_light_control=False)
    assert not result.ok and "set_light" in result.problems[0]


@settings(max_examples=60, deadline=None)
@given(
    start=st.floats(-90, 90, allow_nan=False),
    span=st.floats(0, 180, allow_nan=False),
    step=st.floats(0.01, 50, allow_nan=False),
)
def test_sweep_angles_cover_start_to_stop_in_at_most_step_increments(start, span, step):
    stop = start + span
    angles = sweep_angles(start, stop, step)
    assert angles[0] == pytest.approx(start, abs=1e-8)
    assert angles[-1] == pytest.approx(stop, abs=1e-8)
    gaps = [b - a for a, b in zip(angles, angles[1:], strict=False)]
    assert all(0 < g <= step * (1 + 1e-6) + 1e-8 for g in gaps)  # SNAP_FRACTION of a step at most
    assert len(angles) <= math.floor(span / step + 1e-9) + 2


def test_sweep_angles_snap_rounding_dust_onto_stop_and_append_a_real_remainder():
    """Found by Hypothesis: 0..60.00000006 step 1 lost its stop (relative threshold at |stop|)."""
    dust = sweep_angles(0.0, 60.000000059604645, 1.0)
    assert len(dust) == 61 and dust[-1] == pytest.approx(60.000000059604645, abs=1e-9)
    real = sweep_angles(0.0, 60.5, 1.0)
    assert real[-2:] == [60.0, 60.5]

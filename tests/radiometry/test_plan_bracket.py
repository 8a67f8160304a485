"""Plans with an HDR bracket and a white-reference visit; the runner sets the exposures."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from acquisition.config import PlanConfig
from acquisition.plan import Step, build_plan, dry_run


def test_a_bracket_multiplies_every_light_and_dark_frame_by_its_stops():
    cfg = PlanConfig(
        start=0, stop=10, step=5, frames_per_angle=2, dark_frames=3, bracket={"stops": [-1, 0, 2]}
    )
    steps = build_plan(cfg)
    light = [s for s in steps if s.kind == "light"]
    dark = [s for s in steps if s.kind == "dark"]
    assert len(light) == 3 * 2 * 3 and len(dark) == 3 * 3
    first = [s for s in light if s.step == 0]
    assert [s.exposure_scale for s in first] == [0.5, 1.0, 4.0, 0.5, 1.0, 4.0]
    assert [s.exposure_scale for s in dark] == [0.5, 1.0, 4.0] * 3  # the dark signal of each exposure
    rec = first[0].to_record()
    assert rec["exposure_scale"] == 0.5 and Step.from_record(rec) == first[0]


def test_without_a_bracket_the_records_are_unchanged():
    steps = build_plan(PlanConfig(start=0, stop=5, step=5))
    assert all("exposure_scale" not in s.to_record() for s in steps)


@pytest.mark.parametrize("stops", [[], [0, 0], [float("nan")], [30]])
def test_bad_stops_are_refused(stops):
    with pytest.raises(ValidationError, match="bracket.stops"):
        PlanConfig(bracket={"stops": stops})


def test_the_white_visit_comes_after_the_forward_sweep_and_needs_a_target_hook():
    cfg = PlanConfig(start=0, stop=10, step=5, dark_frames=1, white_reference={"angle_deg": 60, "frames": 2})
    steps = build_plan(cfg)
    kinds = [s.kind for s in steps]
    assert kinds == ["light", "light", "light", "white", "white", "dark"]
    assert {s.angle_deg for s in steps if s.kind == "white"} == {60.0}
    ok = dry_run(steps, (0, 90), 60.0, cfg)
    assert ok.ok
    bad = dry_run(steps, (0, 90), 60.0, cfg, has_target_control=False)
    assert not bad.ok and "set_target" in bad.problems[0]


def test_a_bracketed_session_records_the_exposures(tmp_path):
    from acquisition.reader import read_session
    from gonio import backends
    from gonio.config import load_config

    cfg = load_config(
        Path(__file__).resolve().parents[2] / "configs" / "sim-webcam.toml",
        ["plan.stop=10.0", "plan.frames_per_angle=1", "plan.bracket={stops=[-2,0,3]}"],
    )
    res = backends.capture_config(cfg, tmp_path / "s")
    assert res.status == "complete"
    data = read_session(tmp_path / "s")
    light = [f.record for f in data.frames if f.record["kind"] == "light" and f.record["step"] == 1]
    assert [r["exposure_s"] for r in light] == pytest.approx([0.0025, 0.01, 0.08])
    white = [f.record for f in data.frames if f.record["kind"] == "white"]
    assert len(white) == 2 * 2 * 3 and white[0]["meta"]["target"] == "reference"  # before and after
    assert {r["step"] for r in white} == {0, 4}
    after = [f.record for f in data.frames if f.record["kind"] != "white" and f.record["step"] > 0]
    assert all("target" not in r["meta"] for r in after)
    events = [e for e in data.events if e.get("kind") in ("dark-check", "invalid-frame")]
    assert not events  # the dark check judges only the shortest exposure of a bracket


@pytest.mark.parametrize("mode", ["fixed", "auto"])
def test_a_resumed_bracketed_session_holds_the_same_bytes(tmp_path, mode):
    import json

    from acquisition.reader import read_session
    from gonio import backends
    from gonio.config import load_config

    cfg = load_config(
        Path(__file__).resolve().parents[2] / "configs" / "sim-webcam.toml",
        [
            "plan.stop=15.0",
            "plan.frames_per_angle=1",
            "plan.bracket={stops=[-1,0,2]}",
            f'plan.exposure.mode="{mode}"',
        ],
    )
    full, part = tmp_path / "full", tmp_path / "part"
    assert backends.capture_config(cfg, full).status == "complete"
    assert backends.capture_config(cfg, part).status == "complete"
    lines = (part / "manifest.jsonl").read_text().splitlines()
    frames = [i for i, ln in enumerate(lines) if json.loads(ln)["type"] == "frame"]
    keep = lines[: frames[3] + 1]  # interrupted after 4 frames: after the first stop of the second bracket
    (part / "manifest.jsonl").write_text("\n".join(keep) + "\n")
    assert backends.capture_config(cfg, part, resume=True).status == "complete"
    a = {(f.record["step"], f.record["repeat"]): f.record["sha256"] for f in read_session(full).frames}
    b = {(f.record["step"], f.record["repeat"]): f.record["sha256"] for f in read_session(part).frames}
    assert a == b


def test_white_visits_before_after_and_every_n_angles():
    def kinds(**white):
        cfg = PlanConfig(
            start=0,
            stop=15,
            step=5,
            return_sweep=white.pop("ret", False),
            white_reference={"angle_deg": 60, "frames": 1, **white},
        )
        return [s.kind[0] + (f"{s.angle_deg:g}" if s.kind == "light" else "") for s in build_plan(cfg)]

    assert kinds() == ["l0", "l5", "l10", "l15", "w"]
    assert kinds(before=True) == ["w", "l0", "l5", "l10", "l15", "w"]
    assert kinds(every=2) == ["l0", "l5", "w", "l10", "l15", "w"]  # no second visit right after
    assert kinds(before=True, ret=True) == [
        "w",
        "l0",
        "l5",
        "l10",
        "l15",
        "w",
        *["l15", "l10", "l5", "l0"],
        "w",
    ]

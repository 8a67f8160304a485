"""Ctrl-C (first: finish the frame and stop; second: stop at once) at every step of a sweep: the
move, the settle wait, the camera capture, the frame file's write, its manifest append and just
after it was recorded, at the first, a middle and the last frame. Every time: no frame recorded
twice, the session reads back without problems, and `--resume` completes it to exactly the
content of an uninterrupted run (the QCoDeS report: the last point written twice after an
interrupt)."""

from __future__ import annotations

import pytest
from rel_harness import CTRL_C_PHASES, interrupt_at  # noqa: E402 (loaded by conftest)

from acquisition.capture import capture
from acquisition.reader import read_session
from gonio import backends

PLAN = {"start": 0, "stop": 20, "step": 10, "frames_per_angle": 2}  # 3 visits x 2 frames


@pytest.fixture(scope="module")
def reference(tmp_path_factory, harness):
    cfg = harness.small_config(plan=PLAN)
    path = tmp_path_factory.mktemp("ref") / "s"
    capture(cfg, backends.build_rig(cfg), path)
    data = read_session(path, verify=True)
    assert harness.check_one_frame_per_step(data) == []
    return data


@pytest.mark.parametrize("presses", [1, 2], ids=["first-ctrl-c", "second-ctrl-c"])
@pytest.mark.parametrize("phase", CTRL_C_PHASES)
def test_ctrl_c_at_every_step_records_no_frame_twice_and_resumes(
    harness, reference, tmp_path, phase, presses
):
    cfg = harness.small_config(plan=PLAN)
    per_visit = 1 if phase in ("move", "settle") else 2
    for occurrence in (0, per_visit, 3 * per_visit - 1):  # first, middle and last frame (or visit)
        out = interrupt_at(cfg, tmp_path / f"{occurrence}", phase, occurrence, presses, reference)
        assert out.hit, out
        assert out.problems == [], out
        # a first Ctrl-C during the last frame lets it finish: then the sweep is simply complete
        assert out.status == ("complete" if presses == 1 and out.frames_before == 6 else "interrupted"), out
        if presses == 1 and phase in ("capture", "write", "manifest-append", "recorded"):
            assert out.frames_before == occurrence + 1, out  # the frame in progress was finished
        if presses == 2 and phase in ("capture", "write", "manifest-append"):
            assert out.frames_before == occurrence, out  # stopped at once: that frame not recorded
        if presses == 2 and phase == "recorded":
            assert out.frames_before == occurrence + 1, out

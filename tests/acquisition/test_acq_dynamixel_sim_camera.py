"""A Dynamixel stage (the emulated XM430 on a pty, through the real SDK) with the simulated camera."""

from __future__ import annotations

import pytest

from acquisition.capture import capture
from acquisition.reader import read_session
from gonio import backends

# The tests marked PTY_RETRY talk to the Dynamixel emulator through a pty in real time; on 2 shared
# cores the emulator thread can miss the SDK's packet timeout under load, so such a test is retried
# (twice; `-r R` in addopts lists every rerun in the summary). Nothing else is retried.
PTY_RETRY = pytest.mark.flaky(reruns=2, reruns_delay=0.2)

pty_server = pytest.importorskip("sim.dxl.pty_server")
pytest.importorskip("dynamixel_sdk")


@PTY_RETRY
def test_dynamixel_stage_with_sim_camera_captures_verified_angles(config, session_dir):
    with pty_server.start_device(dynamics="ideal", initial_deg=0.0) as dev:
        cfg = config(
            {"start": 0, "stop": 10, "step": 5, "settle_s": 0.02},
            stage={"backend": "dynamixel", "port": dev.port, "timeout_s": 0.05,
                   "profile_velocity_deg_s": 100.0},
        )
        rig = backends.build_rig(cfg)
        assert type(rig.clock).__name__ == "WallClock"  # real hardware: the wall clock
        result = capture(cfg, rig, session_dir, ground_truth=backends.ground_truth(cfg))
        assert result.status == "complete", result.reason
        assert dev.device.get("torque_enable") == 0  # torque off at the end
    data = read_session(session_dir)
    assert [f.angle_deg for f in data.frames] == [0.0, 5.0, 10.0]
    for f in data.frames:
        assert abs(f.measured_deg - f.angle_deg) <= cfg.plan.tolerance_deg
        # the camera rendered at the angle the stage reports
        assert abs(f.meta["true_angle_deg"] - f.measured_deg) <= cfg.plan.tolerance_deg
    stage = data.start["rig"]["stage"]
    assert stage["backend"] == "dynamixel" and stage["model_number"] == 1020

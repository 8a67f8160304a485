"""Servo faults: transient ones are retried with backoff and the sweep completes with every angle
verified; a stall, a hardware alert or a vanished port aborts (torque off where possible, fault
named, exit code 3) and `--resume` continues once the fault is cleared (REBOOT clears an alert).

Two rigs: the simulated stage (faults per transaction, sim clock) and the real `rig.dynamixel`
driver through the unmodified dynamixel_sdk against the Protocol 2.0 emulator on a pty.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest

from acquisition.capture import capture
from acquisition.reader import read_session
from gonio import backends

# The tests marked PTY_RETRY talk to the Dynamixel emulator through a pty in real time; on 2 shared
# cores the emulator thread can miss the SDK's packet timeout under load, so such a test is retried
# (twice; `-r R` in addopts lists every rerun in the summary). Nothing else is retried.
PTY_RETRY = pytest.mark.flaky(reruns=2, reruns_delay=0.2)

TOL = 0.2  # plan.tolerance_deg default


def _verified(data, tol: float = TOL) -> list[str]:
    """Frames whose read-back or true (rendered) angle is not within tol of the commanded angle."""
    bad = []
    for f in data.frames:
        true = f.meta.get("true_angle_deg", f.measured_deg)
        if abs(f.measured_deg - f.angle_deg) > tol or abs(true - f.angle_deg) > tol:
            bad.append(f"step {f.step}: commanded {f.angle_deg}, read {f.measured_deg}, true {true}")
    return bad


def _retry_delays(data) -> list[tuple[int, float, float]]:
    """(attempt, announced delay, t) of every retry event."""
    out = []
    for e in data.events:
        m = re.search(r"retry (\d+)/\d+ in ([0-9.]+) s", e.get("message", ""))
        if m:
            out.append((int(m.group(1)), float(m.group(2)), float(e["t"])))
    return out


# --- simulated stage ---------------------------------------------------------------------------

@pytest.mark.parametrize(
    "faults",
    [
        {"no_reply": 0.08, "seed": 1},
        {"crc_error": 0.08, "seed": 2},
        {"no_reply": 0.05, "crc_error": 0.01, "seed": 3},
        {"drop_burst_at": [7, 40, 90], "drop_burst_length": 3},
    ],
    ids=["timeouts", "crc", "mixed", "bursts"],
)
def test_transient_servo_faults_are_retried_and_every_angle_is_verified(small_config, tmp_path, faults):
    cfg = small_config(stage={"faults": faults})
    rig = backends.build_rig(cfg)
    result = capture(cfg, rig, tmp_path / "s")
    assert result.status == "complete", result.reason
    data = read_session(tmp_path / "s")
    assert sorted(f.key for f in data.frames) == sorted((s["step"], s["repeat"]) for s in data.steps)
    assert _verified(data) == []
    injected = rig.stage.faults.counts
    assert injected["no-reply"] + injected["crc"] > 0
    # every injected fault was seen and retried, each retry an event naming its kind
    retried = [e for e in data.events if e["level"] == "warning" and e["kind"] in ("timeout", "crc")]
    assert len(retried) == injected["no-reply"] + injected["crc"] == result.retries
    # exponential backoff: the k-th consecutive retry waits backoff_s * 2**(k-1) of rig time
    for attempt, delay, _ in _retry_delays(data):
        assert delay == pytest.approx(cfg.plan.backoff_s * 2 ** (attempt - 1))
    if "drop_burst_at" in faults:
        attempts = [a for a, _, _ in _retry_delays(data)]
        assert attempts.count(3) == 3  # each burst of 3 needed the third retry, none a fourth


def test_burst_longer_than_the_retries_aborts_and_resume_completes(harness, tmp_path):
    h = harness
    base = [str(h.SANDPAPER), "--quiet", *h.set_args(h.KILL_OVERRIDES)]
    out = tmp_path / "s"
    burst = ["--set", "stage.faults.drop_burst_at=[30]", "--set", "stage.faults.drop_burst_length=50"]
    rc, _, err = h.run_cli(["capture", *base, "--out", str(out), *burst])
    assert rc == 3, err
    data = read_session(out)
    assert data.status == "aborted" and data.reason.startswith("timeout:")
    assert "still failing after 3 retries" in data.reason
    faults = [e for e in data.events if e["level"] == "fault"]
    assert faults and faults[0]["kind"] == "timeout"
    assert 0 < len(data.frames) < len(data.steps)
    assert _verified(data) == []
    # the fault is cleared (the config without it): resume records only what is missing
    rc, _, err = h.run_cli(["capture", *base, "--resume", str(out)])
    assert rc == 0, err
    assert h.check_one_frame_per_step(read_session(out)) == []


def test_stall_aborts_without_capturing_at_the_unreached_angle(small_config, tmp_path):
    cfg = small_config(stage={"faults": {"stall_at_deg": 42.5}})
    rig = backends.build_rig(cfg)
    result = capture(cfg, rig, tmp_path / "s")
    assert (result.status, result.exit_code, result.fault_kind) == ("aborted", 3, "stall")
    data = read_session(tmp_path / "s")
    assert max(f.angle_deg for f in data.frames) == 40.0  # nothing captured at 45 deg or beyond
    assert _verified(data) == []
    assert not rig.stage.servo.torque  # torque off on the way out
    resumed = capture(small_config(), backends.build_rig(small_config()), tmp_path / "s", resume=True)
    assert resumed.status == "complete"
    planned = {(s["step"], s["repeat"]) for s in data.steps}
    assert read_session(tmp_path / "s").frames_by_key().keys() == planned


@pytest.mark.parametrize("kind", ["overload", "overheating", "input-voltage"])
def test_hardware_alert_aborts_with_torque_off_and_the_fault_named(small_config, tmp_path, kind):
    cfg = small_config(stage={"faults": {"hardware_alert_at_deg": 47.0, "hardware_alert_kind": kind}})
    rig = backends.build_rig(cfg)
    result = capture(cfg, rig, tmp_path / "s")
    assert (result.status, result.exit_code, result.fault_kind) == ("aborted", 3, "hardware-alert")
    assert kind.replace("-", " ") in result.reason.replace("-", " ")
    assert not rig.stage.servo.torque
    data = read_session(tmp_path / "s")
    assert data.status == "aborted" and "hardware-alert" in data.reason
    assert max(f.angle_deg for f in data.frames) < 50.0 and _verified(data) == []


def test_port_lost_mid_sweep_aborts_with_exit_code_3_then_resumes(harness, tmp_path):
    h = harness
    base = [str(h.SANDPAPER), "--quiet", *h.set_args(h.KILL_OVERRIDES)]
    out = tmp_path / "s"
    rc, _, err = h.run_cli(["capture", *base, "--out", str(out), "--set", "stage.faults.port_lost_after=60"])
    assert rc == 3 and "port-lost" in err
    data = read_session(out)
    assert data.status == "aborted" and data.reason.startswith("port-lost")
    assert [e["kind"] for e in data.events if e["level"] == "fault"][0] == "port-lost"
    rc, _, err = h.run_cli(["capture", *base, "--resume", str(out)])
    assert rc == 0, err
    final = read_session(out)
    assert h.check_one_frame_per_step(final) == [] and _verified(final) == []


# --- the real driver against the pty Dynamixel --------------------------------------------------

pty_server = pytest.importorskip("sim.dxl.pty_server")
ReplyDelay = pty_server.ReplyDelay


def _rig_toml(tmp_path: Path, port: str) -> Path:
    path = tmp_path / "rig.toml"
    path.write_text(f"""
[scene]
seed = 3
[scene.sensor]
width = 64
height = 48
[stage]
backend = "dynamixel"
port = "{port}"
timeout_s = 0.04
retries = 6
retry_backoff_s = 0.002
[camera]
backend = "sim"
[plan]
settle_s = 0.0
poll_s = 0.002
confirm_black = false
fsync = false
""")
    return path


@PTY_RETRY
def test_dynamixel_timeouts_and_crc_errors_are_retried_through_the_real_driver(harness, tmp_path):
    from sim.config import FaultConfig

    faults = FaultConfig(no_reply=0.05, crc_error=0.02, drop_burst_at=[50], drop_burst_length=3, seed=9)
    with pty_server.start_device(dynamics="ideal", faults=faults) as dev:
        from gonio.config import load_config

        cfg = load_config(_rig_toml(tmp_path, dev.port))
        rig = backends.build_rig(cfg)
        result = capture(cfg, rig, tmp_path / "s")
        injected = dict(dev.device.faults.counts)
    assert result.status == "complete", result.reason
    assert injected["no-reply"] + injected["crc"] >= 5
    assert rig.stage.retries_done >= injected["no-reply"] + injected["crc"] - 1  # a lost reply to the last
    data = read_session(tmp_path / "s")
    assert harness.check_one_frame_per_step(data) == [] and _verified(data) == []


@PTY_RETRY
def test_dynamixel_alert_aborts_then_check_rig_reboot_and_resume_complete(harness, tmp_path):
    from sim.config import FaultConfig

    h = harness
    with pty_server.start_device(dynamics="ideal", faults=FaultConfig(hardware_alert_at_deg=32.0)) as dev:
        toml = _rig_toml(tmp_path, dev.port)
        out = tmp_path / "s"
        rc, _, err = h.run_cli(["capture", str(toml), "--out", str(out), "--quiet"])
        assert rc == 3 and "hardware-alert" in err, err
        assert dev.device.get("torque_enable") == 0  # torque off
        assert dev.device.get("hardware_error_status") != 0
        data = read_session(out)
        assert data.status == "aborted" and "overload" in data.reason
        assert max(f.angle_deg for f in data.frames) <= 30.0 and _verified(data) == []
        # resuming without clearing the alert is refused at connect, cleanly
        rc, _, err = h.run_cli(["capture", str(toml), "--resume", str(out), "--quiet"])
        assert rc == 3 and "hardware alert" in err
        # REBOOT (check-rig --reboot) clears it; the resume then completes the sweep
        rc, _, err = h.run_cli(["check-rig", str(toml), "--reboot", "--no-frame"])
        assert rc == 0, err
        assert dev.device.get("hardware_error_status") == 0
        rc, _, err = h.run_cli(["capture", str(toml), "--resume", str(out), "--quiet"])
        assert rc == 0, err
    final = read_session(out)
    assert h.check_one_frame_per_step(final) == [] and _verified(final) == []


@PTY_RETRY
def test_dynamixel_port_vanishing_mid_sweep_aborts_and_resumes_on_a_new_port(harness, tmp_path):
    from sim.config import FaultConfig

    h = harness
    out = tmp_path / "s"
    with pty_server.start_device(dynamics="ideal", faults=FaultConfig(port_lost_after=70)) as dev:
        rc, _, err = h.run_cli(["capture", str(_rig_toml(tmp_path, dev.port)), "--out", str(out), "--quiet"])
        assert not dev.alive
    assert rc == 3 and "port-lost" in err, err
    data = read_session(out)
    assert data.status == "aborted" and data.reason.startswith("port-lost")
    assert 0 < len(data.frames) < len(data.steps) and _verified(data) == []
    # torque off was attempted and, the port being gone, recorded as impossible
    assert any(e["level"] == "fault" and "torque off failed" in e["message"] for e in data.events)
    with pty_server.start_device(dynamics="ideal") as dev:  # plugged back in (a new pty path)
        toml = _rig_toml(tmp_path, dev.port)
        rc, _, err = h.run_cli(["capture", str(toml), "--resume", str(out), "--quiet"])
    assert rc == 0, err
    final = read_session(out)
    assert h.check_one_frame_per_step(final) == [] and _verified(final) == []


# --- late replies through a whole capture (issue 12) --------------------------------------------------

LATE_TIMEOUT, LATE = 0.05, 0.15


@pytest.mark.parametrize("late", [
    [ReplyDelay(LATE, first=0, count=3)],
    [ReplyDelay(LATE, first=20, count=1), ReplyDelay(LATE, first=45, count=1),
     ReplyDelay(LATE, first=70, count=2)],
], ids=["first-three", "singles"])
def test_capture_with_late_replies_completes_and_every_frame_is_where_the_servo_truly_was(
        harness, tmp_path, late):
    h = harness
    with pty_server.start_device(dynamics="ideal", late=late) as dev:
        cfg = h.pty_config(dev.port, seed=4, timeout_s=LATE_TIMEOUT)
        rig, offset = h.traced_pty_rig(cfg, dev)
        stage = rig.stage
        result = capture(cfg, rig, tmp_path / "s")
        audit = h.audit_stage(stage, dev, offset)
    assert result.status == "complete", result.reason
    assert audit["late sent"] == sum(d.count for d in late) and audit["stale"] == 0, audit
    truth = h.true_angle_report(read_session(tmp_path / "s"))
    assert truth["frames"] == 19 and truth["off"] == 0, truth["bad"]


def test_replies_that_become_late_and_stay_late_abort_with_the_setting_named_and_torque_off(
        harness, tmp_path):
    h = harness
    with pty_server.start_device(dynamics="ideal", late=[ReplyDelay(LATE, first=50)]) as dev:
        cfg = h.pty_config(dev.port, seed=4, timeout_s=LATE_TIMEOUT)
        rig, offset = h.traced_pty_rig(cfg, dev)
        stage = rig.stage
        result = capture(cfg, rig, tmp_path / "s")
        time.sleep(2 * LATE)  # the torque-off WRITE's reply is late too, but the servo executed it
        torque = dev.device.get("torque_enable")
        audit = h.audit_stage(stage, dev, offset)
    assert result.status == "aborted" and result.exit_code == 3 and result.fault_kind == "late-reply", result
    assert "stage.timeout_s = 0.05 s" in result.reason and "latency timer" in result.reason
    assert torque == 0
    assert audit["stale"] == 0, audit
    data = read_session(tmp_path / "s")
    truth = h.true_angle_report(data)
    assert 0 < truth["frames"] < 19 and truth["off"] == 0, truth["bad"]

"""rig.dynamixel against an emulated servo whose replies arrive later than stage.timeout_s.

Scenarios from issue 12: every reply late, the first few late, a single one late; through the
connect path, check-rig, and angle()/is_moving(). Each test audits what the driver accepted against
what the emulator answered (sim.dxl.audit): no stale reply is ever taken as data.
"""

from __future__ import annotations

import argparse
import io
import threading

import pytest

from rig.clock import WallClock
from rig.config import DynamixelStageConfig
from rig.dynamixel import DynamixelStage
from rig.protocols import RigError

pytestmark = pytest.mark.flaky(reruns=2, reruns_delay=0.2)

pty_server = pytest.importorskip("sim.dxl.pty_server")
from sim.dxl.audit import audit_replies  # noqa: E402
from sim.dxl.device import ReplyDelay  # noqa: E402

PULSE_DEG = 360.0 / 4096
TIMEOUT = 0.1
LATE = 0.18  # later than TIMEOUT plus the wire time, on any machine


def _cfg(port: str, **kw) -> DynamixelStageConfig:
    base = dict(backend="dynamixel", port=port, timeout_s=TIMEOUT, retries=3, retry_backoff_s=0.001)
    base.update(kw)
    return DynamixelStageConfig(**base)


def _audit(stage: DynamixelStage, dev, offset: int) -> dict[str, int]:
    accepted = [(k, pkt.error, pkt.params) for k, pkt in stage.trace]
    return audit_replies(accepted, dev.device.reply_log, offset, stage.cfg.timeout_s)


def _connect(dev, **kw) -> tuple[DynamixelStage, int]:
    dev.device.reply_log = []
    offset = dev.device.counts["packets"]
    return DynamixelStage(_cfg(dev.port, **kw), WallClock(), trace=True), offset


def test_every_reply_late_stops_with_the_setting_named():
    with pty_server.start_device(late=[ReplyDelay(LATE)]) as dev:
        dev.device.reply_log = []
        with pytest.raises(RigError) as info:
            DynamixelStage(_cfg(dev.port), WallClock())
        msg = str(info.value)
        assert info.value.kind == "late-reply" and not info.value.transient, msg
        assert "stage.timeout_s = 0.1 s" in msg and "latency timer to 1 ms" in msg, msg
        assert "alert" not in msg and "Status Return Level" not in msg, msg
        assert dev.device.get("torque_enable") == 0  # nothing was switched on
        assert dev.device.counts["late_replies"] >= 2


def test_first_few_replies_late_connects_with_true_values():
    with pty_server.start_device(late=[ReplyDelay(LATE, first=0, count=3)], initial_deg=12.0) as dev:
        stage, offset = _connect(dev)
        with stage:
            assert stage.identity()["model_number"] == 1020
            assert stage.hardware_error_status() == 0
            assert dev.device.get("status_return_level") == 2
            assert stage.angle() == pytest.approx(12.0, abs=PULSE_DEG)
            assert stage.resyncs >= 1
            audit = _audit(stage, dev, offset)
        assert audit["late sent"] == 3 and audit["stale"] == 0, audit


@pytest.mark.parametrize("which", ["angle", "is_moving"])
def test_single_late_reply_is_never_read_as_data(which):
    """The late reply holds the old value; the servo moves (behind the driver's back) before the
    retry; the retry must see the new value, not the stale one (the SDK took the stale one)."""
    dynamics = "ideal" if which == "angle" else "motor"
    with pty_server.start_device(dynamics=dynamics) as dev:
        stage, offset = _connect(dev, profile_velocity_deg_s=20.0)
        with stage:
            assert stage.angle() == pytest.approx(0.0, abs=PULSE_DEG)
            assert stage.is_moving() is False
            dev.device.delay_next(1, LATE)
            goal = (512).to_bytes(4, "little")  # 45 deg
            timer = threading.Timer(0.03, lambda: dev.device.write_bytes(116, goal))
            timer.start()
            got = stage.angle() if which == "angle" else stage.is_moving()
            timer.join()
            if which == "angle":
                assert got == pytest.approx(45.0, abs=PULSE_DEG)  # the stale reply said 0 deg
            else:
                assert got is True  # the stale reply said "not moving"; a 45 deg move takes > 2 s
            assert stage.late_replies >= 1
            audit = _audit(stage, dev, offset)
        assert audit["late sent"] == 1 and audit["stale"] == 0, audit


def test_late_write_reply_is_not_taken_as_the_next_read():
    """A WRITE's late reply (no params) never answers the READ behind it (the SDK took it: 0xA1)."""
    with pty_server.start_device() as dev:
        stage, offset = _connect(dev)
        with stage:
            dev.device.delay_next(1, LATE)
            stage.move_to(20.0)  # the write's reply is late: retried after a resync
            assert stage.hardware_error_status() == 0
            assert stage.angle() == pytest.approx(20.0, abs=PULSE_DEG)
            audit = _audit(stage, dev, offset)
        assert audit["late sent"] == 1 and audit["stale"] == 0, audit


def _check_rig(tmp_path, port: str) -> tuple[int, str]:
    from gonio.commands import check_rig

    toml = tmp_path / "rig.toml"
    toml.write_text(f'[stage]\nbackend = "dynamixel"\nport = "{port}"\ntimeout_s = {TIMEOUT}\n'
                    'retries = 3\nretry_backoff_s = 0.001\n[camera]\nbackend = "sim"\n[scene]\nseed = 1\n')
    parser = argparse.ArgumentParser(prog="gonio")
    check_rig.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["check-rig", str(toml), "--no-frame"])
    out = io.StringIO()
    try:
        rc = args.run(args, out=out)
    except RigError as exc:
        return 3, out.getvalue() + f"\nRigError({exc.kind}): {exc}"
    return rc, out.getvalue()


@pytest.mark.parametrize("late", [ReplyDelay(LATE, first=2, count=3), ReplyDelay(LATE, first=5, count=1),
                                  ReplyDelay(0.25, first=1, count=2)], ids=["three", "single", "two-250ms"])
def test_check_rig_with_late_replies_reports_no_phantom_alert(tmp_path, late):
    with pty_server.start_device(late=[late]) as dev:
        rc, out = _check_rig(tmp_path, dev.port)
        assert rc == 0, out
        assert "hardware error status: 0x00" in out and "alert" not in out, out
        assert "present angle: 0.000 deg" in out, out


def test_check_rig_every_reply_late_names_the_setting(tmp_path):
    with pty_server.start_device(late=[ReplyDelay(LATE)]) as dev:
        rc, out = _check_rig(tmp_path, dev.port)
        assert rc == 3
        assert "late-reply" in out and "stage.timeout_s = 0.1 s" in out and "latency timer" in out, out
        assert "alert" not in out, out

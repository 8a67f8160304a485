"""rig.dynamixel through the real dynamixel_sdk against the emulated XM430 on a pty (sim.dxl)."""

from __future__ import annotations

import signal

import pytest

from rig.clock import WallClock
from rig.config import DynamixelStageConfig
from rig.dynamixel import (
    MODE_EXTENDED_POSITION,
    DynamixelStage,
    hardware_error_names,
    to_signed32,
    to_unsigned32,
)
from rig.protocols import RigError, Stage

# The tests marked PTY_RETRY talk to the Dynamixel emulator through a pty in real time; on 2 shared
# cores the emulator thread can miss the SDK's packet timeout under load, so such a test is retried
# (twice; `-r R` in addopts lists every rerun in the summary). Nothing else is retried.
PTY_RETRY = pytest.mark.flaky(reruns=2, reruns_delay=0.2)

pty_server = pytest.importorskip("sim.dxl.pty_server")

PULSE_DEG = 360.0 / 4096


def _cfg(port: str, **kw) -> DynamixelStageConfig:
    base = dict(backend="dynamixel", port=port, timeout_s=0.05, retries=3, retry_backoff_s=0.001)
    base.update(kw)
    return DynamixelStageConfig(**base)


def _settle(stage: DynamixelStage, target: float, timeout_s: float = 5.0) -> float:
    clock = WallClock()
    t0 = clock.now()
    while clock.now() - t0 < timeout_s:
        if not stage.is_moving() and abs(stage.angle() - target) < 2 * PULSE_DEG:
            return stage.angle()
        clock.sleep(0.002)
    raise AssertionError(f"stage did not settle at {target} (at {stage.angle()})")


@pytest.fixture
def device():
    with pty_server.start_device(model="xm430-w350", dxl_id=1, dynamics="ideal", baudrate=57600) as dev:
        yield dev


def test_signed_conversion_round_trips():
    for v in (0, 1, -1, 4095, -4096, 2**31 - 1, -(2**31)):
        assert to_signed32(to_unsigned32(v)) == v
    assert to_signed32(0xFFFFFFF6) == -10
    assert hardware_error_names(0x24) == ["overheating", "overload"]


@PTY_RETRY
def test_connect_identity_and_setup_written(device):
    cfg = _cfg(device.port, zero_offset_deg=10.0, min_deg=0.0, max_deg=100.0, profile_velocity_deg_s=45.0)
    with DynamixelStage(cfg, WallClock()) as stage:
        assert isinstance(stage, Stage)
        ident = stage.identity()
        assert ident["model_number"] == 1020 and ident["model_name"] == "XM430-W350"
        assert ident["firmware"] == device.device.get("firmware_version")
        assert (ident["port"], ident["id"], ident["baudrate"]) == (device.port, 1, 57600)
        dev = device.device
        # limits in pulses: servo_deg = 10 + sample_deg
        assert dev.get("min_position_limit") == round(10.0 * 4096 / 360)
        assert dev.get("max_position_limit") == round(110.0 * 4096 / 360)
        assert stage.position_limits_pulses() == (
            dev.get("min_position_limit"),
            dev.get("max_position_limit"),
        )
        assert dev.get("profile_velocity") == round(45.0 / 6.0 / 0.229)
        assert dev.get("profile_acceleration") >= 1
        assert abs(stage.max_speed_deg_s() - 45.0) < 0.229 * 6
        assert dev.get("torque_enable") == 1
        assert stage.limits() == (0.0, 100.0)


@PTY_RETRY
def test_sweep_moves_and_reads_back(device):
    with DynamixelStage(_cfg(device.port), WallClock()) as stage:
        for target in range(0, 91, 5):
            stage.move_to(float(target))
            got = _settle(stage, float(target))
            assert abs(got - target) <= PULSE_DEG / 2 + 1e-9  # whole pulses: at most half a pulse off
            assert device.device.get("goal_position") == stage.deg_to_pulses(target)


@PTY_RETRY
def test_gear_ratio_and_offset_map_sample_angles(device):
    cfg = _cfg(device.port, gear_ratio=3.0, zero_offset_deg=20.0, max_deg=90.0)
    with DynamixelStage(cfg, WallClock()) as stage:
        stage.move_to(30.0)
        _settle(stage, 30.0)
        servo_deg = device.device.get("present_position") * PULSE_DEG
        assert abs(servo_deg - (20.0 + 3.0 * 30.0)) <= PULSE_DEG
        assert abs(stage.angle() - 30.0) <= PULSE_DEG / 3


@PTY_RETRY
def test_out_of_range_target_is_refused_and_nothing_moves(device):
    with DynamixelStage(_cfg(device.port), WallClock()) as stage:
        stage.move_to(20.0)
        _settle(stage, 20.0)
        goal = device.device.get("goal_position")
        for bad in (90.5, -0.5, float("nan"), float("inf")):
            with pytest.raises(RigError) as info:
                stage.move_to(bad)
            assert info.value.kind == "out-of-range" and not info.value.transient
        assert device.device.get("goal_position") == goal


@PTY_RETRY
def test_servo_data_limit_error_is_out_of_range(device):
    from rig.dynamixel import MAX_POSITION_LIMIT

    with DynamixelStage(_cfg(device.port), WallClock()) as stage:
        stage.enable(False)
        stage._write(MAX_POSITION_LIMIT, 500)  # someone narrowed the servo's own limit behind our back
        stage.enable(True)
        with pytest.raises(RigError, match="data limit error") as info:
            stage.move_to(80.0)  # inside the configured limits, beyond the servo's
        assert info.value.kind == "out-of-range" and not info.value.transient


@PTY_RETRY
def test_negative_present_position_is_decoded():
    with pty_server.start_device(dynamics="ideal", initial_deg=-5.0) as dev:
        with DynamixelStage(_cfg(dev.port, min_deg=0.0), WallClock()) as stage:
            assert dev.device.get("present_position") < 0
            assert abs(stage.angle() - (-5.0)) <= PULSE_DEG


@PTY_RETRY
def test_extended_position_mode_negative_goals_round_trip():
    from dynamixel_sdk import PacketHandler, PortHandler

    with pty_server.start_device(dynamics="ideal") as dev:
        port, ph = PortHandler(dev.port), PacketHandler(2.0)
        assert port.openPort() and port.setBaudRate(57600)
        assert ph.write1ByteTxRx(port, 1, 11, MODE_EXTENDED_POSITION)[0] == 0
        port.closePort()
        cfg = _cfg(dev.port, min_deg=-400.0, max_deg=400.0)
        with DynamixelStage(cfg, WallClock()) as stage:
            assert stage.identity()["operating_mode"] == MODE_EXTENDED_POSITION
            for target in (-20.0, -380.0, 370.0):
                stage.move_to(target)
                assert abs(_settle(stage, target) - target) <= PULSE_DEG
            assert dev.device.get("goal_position") == round(370.0 * 4096 / 360)


@PTY_RETRY
@pytest.mark.parametrize("level", [0, 1])
def test_status_return_level_below_2_is_raised_to_2(device, level):
    from dynamixel_sdk import PacketHandler, PortHandler

    port, ph = PortHandler(device.port), PacketHandler(2.0)
    assert port.openPort() and port.setBaudRate(57600)
    assert ph.write1ByteTxRx(port, 1, 68, level)[0] == 0
    port.closePort()
    with DynamixelStage(_cfg(device.port), WallClock()) as stage:
        assert device.device.get("status_return_level") == 2
        stage.move_to(15.0)  # every write is confirmed again
        assert abs(_settle(stage, 15.0) - 15.0) <= PULSE_DEG


@PTY_RETRY
def test_position_mode_refuses_limits_beyond_one_turn(device):
    with pytest.raises(ValueError, match="zero_offset_deg"):
        DynamixelStage(_cfg(device.port, min_deg=-10.0), WallClock())
    # the refused connect left the servo without torque and the port free for the next one
    assert device.device.get("torque_enable") == 0
    with DynamixelStage(_cfg(device.port), WallClock()) as stage:
        assert stage.angle() == pytest.approx(0.0, abs=PULSE_DEG)


@PTY_RETRY
@pytest.mark.parametrize("kind", ["no-reply", "crc"])
def test_dropped_or_corrupt_replies_are_retried(device, kind):
    with DynamixelStage(_cfg(device.port, retries=3), WallClock()) as stage:
        before = stage.retries_done
        device.device.inject(kind, 2)
        stage.move_to(10.0)
        assert stage.retries_done >= before + 2  # (a loaded machine may add a genuine timeout)
        assert abs(_settle(stage, 10.0) - 10.0) <= PULSE_DEG


@PTY_RETRY
def test_burst_longer_than_retries_raises_transient_then_recovers(device):
    with DynamixelStage(_cfg(device.port, retries=2), WallClock()) as stage:
        device.device.inject("no-reply", 3)
        with pytest.raises(RigError) as info:
            stage.angle()
        assert info.value.kind == "timeout" and info.value.transient
        assert "3 attempts" in str(info.value)
        assert stage.angle() == pytest.approx(0.0, abs=PULSE_DEG)  # the next transaction works
        device.device.inject("crc", 3)
        with pytest.raises(RigError) as info:
            stage.is_moving()
        assert info.value.kind == "crc" and info.value.transient


@PTY_RETRY
def test_hardware_alert_is_a_fault_and_reboot_clears_it(device):
    with DynamixelStage(_cfg(device.port), WallClock()) as stage:
        stage.move_to(10.0)
        _settle(stage, 10.0)
        device.device.trip_alert("overheating")
        with pytest.raises(RigError, match="overheating") as info:
            stage.angle()
        assert info.value.kind == "hardware-alert" and not info.value.transient
        assert device.device.get("torque_enable") == 0
        assert stage.hardware_error_status() == 0x04
        stage.reboot()
        assert stage.hardware_error_status() == 0
        assert device.device.get("torque_enable") == 1
        assert device.device.get("min_position_limit") == 0  # set up again after the reboot
        stage.move_to(25.0)
        assert abs(_settle(stage, 25.0) - 25.0) <= PULSE_DEG


@PTY_RETRY
def test_alert_present_at_connect(device):
    device.device.trip_alert("overload")
    with pytest.raises(RigError, match="overload") as info:
        DynamixelStage(_cfg(device.port), WallClock())
    assert info.value.kind == "hardware-alert"
    assert "gonio check-rig CONFIG --reboot" in str(info.value) and "stage.reboot_on_alert" in str(info.value)
    with DynamixelStage(_cfg(device.port), WallClock(), reboot_on_alert=True) as stage:
        assert stage.hardware_error_status() == 0
    device.device.trip_alert("overload")
    with DynamixelStage(_cfg(device.port, reboot_on_alert=True), WallClock()) as stage:  # from the config
        assert stage.hardware_error_status() == 0
        assert device.device.get("torque_enable") == 1


@PTY_RETRY
def test_alert_when_reaching_an_angle():
    from sim.config import FaultConfig

    faults = FaultConfig(hardware_alert_at_deg=40.0, hardware_alert_kind="input-voltage")
    with pty_server.start_device(dynamics="ideal", faults=faults) as dev:
        with DynamixelStage(_cfg(dev.port), WallClock()) as stage:
            with pytest.raises(RigError) as info:  # the ideal servo passes 40 deg at once
                stage.move_to(60.0)
                _settle(stage, 60.0)
            assert info.value.kind == "hardware-alert" and "input voltage" in str(info.value)


@PTY_RETRY
def test_torque_off_on_close_and_close_twice(device):
    stage = DynamixelStage(_cfg(device.port), WallClock())
    assert device.device.get("torque_enable") == 1
    stage.close()
    assert device.device.get("torque_enable") == 0
    stage.close()
    with pytest.raises(RigError) as info:
        stage.angle()
    assert info.value.kind == "closed"


@PTY_RETRY
def test_vanished_port_is_port_lost_and_close_is_clean(device):
    stage = DynamixelStage(_cfg(device.port), WallClock())
    device.vanish()
    with pytest.raises(RigError) as info:
        stage.angle()
    assert info.value.kind == "port-lost" and not info.value.transient
    with pytest.raises(RigError) as info:
        stage.move_to(5.0)
    assert info.value.kind == "port-lost"
    stage.close()  # no exception, nothing left open
    stage.close()


@PTY_RETRY
def test_port_lost_injected_mid_sweep():
    from sim.config import FaultConfig

    with pty_server.start_device(dynamics="ideal", faults=FaultConfig(port_lost_after=40)) as dev:
        stage = DynamixelStage(_cfg(dev.port), WallClock())
        with pytest.raises(RigError) as info:
            for target in range(0, 91, 5):
                stage.move_to(float(target))
                _settle(stage, float(target))
        assert info.value.kind == "port-lost", info.value
        stage.close()


@PTY_RETRY
def test_stuck_is_using_flag_does_not_block(device):
    with DynamixelStage(_cfg(device.port), WallClock()) as stage:
        stage._port.is_using = True  # what a Ctrl-C between transmit and receive leaves behind
        assert stage.angle() == pytest.approx(0.0, abs=PULSE_DEG)
        assert stage._port.is_using is False


@PTY_RETRY
def test_ctrl_c_mid_transaction_turns_torque_off_and_frees_the_port(device):
    stage = DynamixelStage(_cfg(device.port, timeout_s=0.5, retries=0), WallClock())
    assert device.device.get("torque_enable") == 1
    device.device.inject("no-reply", 1)

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGALRM, interrupt)
    signal.setitimer(signal.ITIMER_REAL, 0.05)
    try:
        with pytest.raises(KeyboardInterrupt):
            stage.angle()  # waits for a reply that never comes; Ctrl-C arrives meanwhile
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    assert stage._port.is_using is False
    assert device.device.get("torque_enable") == 0  # the abort path switched the torque off
    assert stage.angle() == pytest.approx(0.0, abs=PULSE_DEG)  # and the port still works
    stage.close()


@PTY_RETRY
def test_wrong_id_names_the_ids_that_answer_and_sends_no_torque_off(device, caplog):
    with pytest.raises(RigError, match=r"broadcast PING finds ID 1 at this baud rate: set stage.id") as info:
        DynamixelStage(_cfg(device.port, id=7, retries=1), WallClock())
    assert info.value.kind == "wrong-id" and not info.value.transient
    # 2 PINGs to ID 7 and one broadcast PING; no torque-off WRITE to a servo that never answered
    assert device.device.counts["packets"] == 3
    assert "torque off failed" not in caplog.text


def test_wrong_baud_rate_says_nothing_answers_at_that_rate(device, caplog):
    with pytest.raises(RigError, match=r"nothing answers a broadcast PING .* at 115200 baud.*stage.baudrate"):
        DynamixelStage(_cfg(device.port, baudrate=115200, retries=1), WallClock())
    assert "torque off failed" not in caplog.text
    assert device.device.get("torque_enable") == 0


def test_baudrate_4_5_mbit_is_set_through_pyserial():
    with pty_server.start_device(baudrate=4_500_000) as dev:
        with DynamixelStage(_cfg(dev.port, baudrate=4_500_000), WallClock()) as stage:
            assert stage._port.ser.baudrate == 4_500_000
            assert stage.identity()["baudrate"] == 4_500_000
            assert stage.angle() == pytest.approx(0.0, abs=PULSE_DEG)


def test_one_turn_jump_is_re_read(device):
    with DynamixelStage(_cfg(device.port), WallClock()) as stage:
        stage.move_to(30.0)
        assert abs(_settle(stage, 30.0) - 30.0) <= PULSE_DEG
        device.device.inject("position-jump", 1)
        assert stage.angle() == pytest.approx(30.0, abs=PULSE_DEG)  # not 390 deg
        assert stage.position_rereads == 1 and device.device.counts["position_jumps"] == 1
        device.device.inject("position-jump", 10)
        with pytest.raises(RigError, match="jumped by one turn") as info:
            stage.angle()
        assert info.value.kind == "position-jump"


def test_a_real_one_turn_move_is_accepted():
    from dynamixel_sdk import PacketHandler, PortHandler

    with pty_server.start_device(dynamics="ideal") as dev:
        port, ph = PortHandler(dev.port), PacketHandler(2.0)
        assert port.openPort() and port.setBaudRate(57600)
        assert ph.write1ByteTxRx(port, 1, 11, MODE_EXTENDED_POSITION)[0] == 0
        port.closePort()
        with DynamixelStage(_cfg(dev.port, min_deg=-400.0, max_deg=400.0), WallClock()) as stage:
            assert stage.angle() == pytest.approx(0.0, abs=PULSE_DEG)
            stage.move_to(360.0)  # the ideal servo is there at once: the next reading is 4096 further
            assert stage.angle() == pytest.approx(360.0, abs=PULSE_DEG)
            assert stage.position_rereads >= 1


def test_missing_port_is_port_lost(tmp_path):
    with pytest.raises(RigError) as info:
        DynamixelStage(_cfg(str(tmp_path / "ttyUSB9")), WallClock())
    assert info.value.kind == "port-lost"


@PTY_RETRY
def test_motor_dynamics_move_settles_within_tolerance():
    with pty_server.start_device(dynamics="motor") as dev:
        cfg = _cfg(dev.port, profile_velocity_deg_s=120.0, profile_acceleration_deg_s2=2000.0)
        with DynamixelStage(cfg, WallClock()) as stage:
            stage.move_to(10.0)
            assert abs(_settle(stage, 10.0, timeout_s=5.0) - 10.0) <= 2 * PULSE_DEG


def test_baudrate_the_adapter_refuses_is_a_clear_error(monkeypatch):
    import serial

    original = serial.Serial._reconfigure_port

    def refuse_4_5_mbit(self, *args, **kwargs):
        if self._baudrate == 4_500_000:
            raise ValueError("Invalid baud rate: 4500000")
        return original(self, *args, **kwargs)

    monkeypatch.setattr(serial.Serial, "_reconfigure_port", refuse_4_5_mbit)
    with pty_server.start_device(baudrate=4_500_000) as dev:
        with pytest.raises(RigError, match=r"cannot run at stage.baudrate = 4500000.*does not list") as info:
            DynamixelStage(_cfg(dev.port, baudrate=4_500_000), WallClock())
        assert info.value.kind == "port-lost"

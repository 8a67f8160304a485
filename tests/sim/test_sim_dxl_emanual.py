"""The emulator against the e-Manual points issue 12 found missing: broadcast REBOOT and
FACTORY_RESET, Indirect Address / Indirect Data, Return Delay Time scheduled from the request,
late replies by number, the one-turn position fault."""

from __future__ import annotations

import os
import select
import time

import pytest

from sim.clock import SimClock
from sim.config import FaultConfig
from sim.dxl import packet as P
from sim.dxl.control_table import MODELS
from sim.dxl.device import DxlDevice, ReplyDelay
from sim.dxl.pty_server import ReplySchedule
from sim.motor import IdealServo


def _device(model: str = "xm430-w350") -> DxlDevice:
    clock = SimClock()
    return DxlDevice(MODELS[model], IdealServo(clock, FaultConfig()), clock)


def _send(dev: DxlDevice, dxl_id: int, inst: int, params: bytes = b"") -> P.Packet | None:
    reply = dev.handle(P.decode(P.encode(dxl_id, inst, params)))
    return None if reply is None else P.decode(reply)


def _write(dev: DxlDevice, addr: int, data: bytes, dxl_id: int = 1) -> int:
    status = _send(dev, dxl_id, P.WRITE, addr.to_bytes(2, "little") + data)
    return -1 if status is None else status.params[0]


def _read(dev: DxlDevice, addr: int, n: int) -> bytes:
    status = _send(dev, 1, P.READ, addr.to_bytes(2, "little") + n.to_bytes(2, "little"))
    assert status is not None and status.params[0] == 0, status
    return status.params[1:]


# --- broadcast REBOOT / FACTORY_RESET ---------------------------------------------------------------

def test_broadcast_reboot_is_executed_without_a_reply():
    dev = _device()
    dev.trip_alert("overload")
    assert dev.get("hardware_error_status") != 0
    assert _send(dev, P.BROADCAST_ID, P.REBOOT) is None
    assert dev.get("hardware_error_status") == 0  # the reboot cleared the alert


@pytest.mark.parametrize("option,keeps_id", [(0x01, True), (0x02, True)])
def test_broadcast_factory_reset_keeping_id_is_executed(option, keeps_id):
    dev = _device()
    assert _write(dev, 9, bytes([10])) == 0  # Return Delay Time 10 (EEPROM, torque is off)
    assert _write(dev, 7, bytes([5])) == 0  # ID 5
    assert _send(dev, P.BROADCAST_ID, P.FACTORY_RESET, bytes([option])) is None
    assert dev.get("return_delay_time") == 250  # factory value again
    assert dev.dxl_id == 5


def test_broadcast_factory_reset_all_is_ignored():
    dev = _device()
    assert _write(dev, 9, bytes([10])) == 0
    assert _send(dev, P.BROADCAST_ID, P.FACTORY_RESET, bytes([0xFF])) is None
    assert dev.get("return_delay_time") == 10  # ignored, as firmware 42+ does
    status = _send(dev, 1, P.FACTORY_RESET, bytes([0xFF]))  # unicast 0xFF is executed
    assert status is not None and status.params[0] == 0
    assert dev.get("return_delay_time") == 250


# --- indirect addressing ------------------------------------------------------------------------------

@pytest.mark.parametrize("model", ["xm430-w350", "xl430-w250"])
def test_indirect_address_factory_values_and_ranges(model):
    dev = _device(model)
    assert int.from_bytes(_read(dev, 168, 2), "little") == 224  # Indirect Address 1
    assert int.from_bytes(_read(dev, 222, 2), "little") == 251  # Indirect Address 28
    assert int.from_bytes(_read(dev, 578, 2), "little") == 634  # Indirect Address 29
    assert int.from_bytes(_read(dev, 632, 2), "little") == 661  # Indirect Address 56
    assert _write(dev, 168, (63).to_bytes(2, "little")) == P.ERR_DATA_RANGE  # targets 64..661
    assert _write(dev, 168, (662).to_bytes(2, "little")) == P.ERR_DATA_RANGE
    assert _write(dev, 252, b"\x00") == P.ERR_ACCESS  # 252..577 is not in the table


def test_indirect_data_reads_and_writes_what_it_points_to():
    dev = _device()
    # Indirect Address 1-4 -> Goal Position (116-119), 5 -> LED (65); 29-32 -> Present Position
    for k, target in enumerate([116, 117, 118, 119, 65]):
        assert _write(dev, 168 + 2 * k, target.to_bytes(2, "little")) == 0
    for k, target in enumerate([132, 133, 134, 135]):
        assert _write(dev, 578 + 2 * k, target.to_bytes(2, "little")) == 0
    assert _write(dev, 64, b"\x01") == 0  # torque on
    assert _write(dev, 168, (120).to_bytes(2, "little")) == P.ERR_ACCESS  # only with the torque off
    assert _write(dev, 224, (1000).to_bytes(4, "little") + b"\x01") == 0  # Goal Position + LED at once
    assert dev.get("goal_position") == 1000 and dev.get("led") == 1
    assert _read(dev, 224, 5) == (1000).to_bytes(4, "little") + b"\x01"
    assert int.from_bytes(_read(dev, 634, 4), "little") == dev.get("present_position") == 1000
    assert _write(dev, 224, b"\x00\x00") == P.ERR_DATA_LENGTH  # half of Goal Position
    assert _write(dev, 634, b"\x00\x00\x00\x00") == P.ERR_ACCESS  # Present Position is read-only


# --- reply schedule: Return Delay Time from the request, in order --------------------------------------

def test_reply_schedule_counts_the_delay_from_the_request_not_from_the_thread():
    s = ReplySchedule()
    # request read at t=0, the thread handles it 3 ms late: still due at 0 + 0.5 ms
    assert s.add(0.0, 0.0005, b"a") == pytest.approx(0.0005)
    # a request read while the first reply waits is due at its own time + delay
    assert s.add(0.0002, 0.0005, b"b") == pytest.approx(0.0007)
    # a late reply holds back the replies behind it (a servo answers in order)
    assert s.add(0.001, 0.2, b"c") == pytest.approx(0.201)
    assert s.add(0.002, 0.0005, b"d") == pytest.approx(0.201)
    assert s.due(0.0004) == [] and s.due(0.0006) == [b"a"] and s.due(0.1) == [b"b"]
    assert s.due(0.3) == [b"c", b"d"] and s.next_due() is None


def test_return_delay_time_is_kept_for_pipelined_requests_on_the_pty():
    from sim.dxl.pty_server import start_device

    with start_device() as dev:
        dev.device.mem[9] = 254  # Return Delay Time 508 us
        fd = os.open(dev.port, os.O_RDWR | os.O_NOCTTY)
        try:
            ping = P.encode(1, P.PING)
            t0 = time.monotonic()
            os.write(fd, ping + ping)  # two requests at once
            got, stamps = b"", []
            while len(got) < 28 and time.monotonic() - t0 < 5.0:
                if select.select([fd], [], [], 0.5)[0]:
                    got += os.read(fd, 64)
                    stamps.append(time.monotonic())
            assert len(got) == 28
            assert stamps[0] - t0 >= 254 * 2e-6  # never before the Return Delay Time
        finally:
            os.close(fd)


def test_late_replies_by_number_and_at_run_time():
    dev = _device()
    dev.late = [ReplyDelay(0.2, first=1, count=2)]
    delays = []
    for _ in range(5):
        _send(dev, 1, P.PING)
        delays.append(dev.last_delay_s)
    assert delays == [0.0, 0.2, 0.2, 0.0, 0.0]
    dev.delay_next(1, 0.3)
    _send(dev, 1, P.PING)
    assert dev.last_delay_s == 0.3 and dev.counts["late_replies"] == 3


def test_position_jump_fault_and_true_position():
    dev = _device()
    assert _write(dev, 64, b"\x01") == 0
    assert _write(dev, 116, (500).to_bytes(4, "little")) == 0
    dev.inject("position-jump", 1)
    assert int.from_bytes(_read(dev, 132, 4), "little") == 500 + 4096
    assert int.from_bytes(_read(dev, 132, 4), "little") == 500
    assert dev.true_position_pulses() == 500

"""The emulated Dynamixel on a pty, driven by the unmodified dynamixel_sdk (Protocol 2.0)."""

import time

import pytest
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupBulkRead,
    GroupBulkWrite,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)

from sim.config import FaultConfig
from sim.dxl import packet as P
from sim.dxl.pty_server import start_device

# The tests marked PTY_RETRY talk to the Dynamixel emulator through a pty in real time; on 2 shared
# cores the emulator thread can miss the SDK's packet timeout under load, so such a test is retried
# (twice; `-r R` in addopts lists every rerun in the summary). Nothing else is retried.
PTY_RETRY = pytest.mark.flaky(reruns=2, reruns_delay=0.2)

ADDR_TORQUE, ADDR_SRL, ADDR_HW_ERR, ADDR_GOAL, ADDR_MOVING, ADDR_POS = 64, 68, 70, 116, 122, 132
ADDR_PROFILE_ACC, ADDR_PROFILE_VEL, ADDR_HOMING = 108, 112, 20


def _signed(v: int) -> int:
    return v - (1 << 32) if v & 0x80000000 else v


@pytest.fixture
def bus(request, monkeypatch):
    # The SDK waits 2 x LATENCY_TIMER + 2 ms (34 ms) for a status packet. On a loaded CI machine the
    # emulator thread can be descheduled for longer than that, so give it the slack of a slow
    # adapter (50 ms latency timer: 102 ms); the protocol behaviour under test is unchanged.
    from dynamixel_sdk import port_handler

    monkeypatch.setattr(port_handler, "LATENCY_TIMER", 50)
    kwargs = getattr(request, "param", {})
    with start_device(**kwargs) as dev:
        port = PortHandler(dev.port)
        assert port.openPort() and port.setBaudRate(kwargs.get("baudrate", 57600))
        try:
            yield dev, port, PacketHandler(2.0)
        finally:
            if dev.alive:
                port.closePort()


def _ok(result):
    comm, err = result[-2], result[-1]
    assert (comm, err) == (COMM_SUCCESS, 0), (comm, err)
    return result[0] if len(result) == 3 else None


@PTY_RETRY
@pytest.mark.parametrize("bus,number", [({"model": "xm430-w350"}, 1020), ({"model": "xl430-w250"}, 1060)],
                         indirect=["bus"])
def test_ping_and_model_number(bus, number):
    dev, port, ph = bus
    assert _ok(ph.ping(port, 1)) == number
    assert _ok(ph.read2ByteTxRx(port, 1, 0)) == number
    assert ph.ping(port, 2)[1] == COMM_RX_TIMEOUT  # nobody there


@PTY_RETRY
def test_broadcast_ping_finds_the_device(bus):
    dev, port, ph = bus
    found, comm = ph.broadcastPing(port)
    assert comm == COMM_SUCCESS and found == {1: [1020, 48]}


def _sweep(port, ph, max_polls=5000):
    _ok(ph.write1ByteTxRx(port, 1, ADDR_TORQUE, 1))
    seen = []
    for deg in range(0, 95, 5):
        goal = round(deg * 4096 / 360)
        _ok(ph.write4ByteTxRx(port, 1, ADDR_GOAL, goal))
        for _ in range(max_polls):
            if not _ok(ph.read1ByteTxRx(port, 1, ADDR_MOVING)):
                break
        else:
            raise AssertionError(f"still moving at {deg} deg")
        seen.append((goal, _signed(_ok(ph.read4ByteTxRx(port, 1, ADDR_POS)))))
    return seen


@PTY_RETRY
def test_sweep_0_to_90_in_5_degree_steps_ideal(bus):
    dev, port, ph = bus
    for goal, pos in _sweep(port, ph):
        assert pos == goal


@PTY_RETRY
@pytest.mark.parametrize("bus", [{"dynamics": "motor"}], indirect=True)
def test_sweep_0_to_90_in_5_degree_steps_motor(bus):
    dev, port, ph = bus
    _ok(ph.write4ByteTxRx(port, 1, ADDR_PROFILE_VEL, 300))  # 412 deg/s
    _ok(ph.write4ByteTxRx(port, 1, ADDR_PROFILE_ACC, 500))  # 10700 deg/s^2
    for goal, pos in _sweep(port, ph):
        # Moving drops below the Moving Threshold (13.7 deg/s) just before the end: a few pulses left
        assert abs(pos - goal) <= 8
    time.sleep(0.3)
    assert abs(_signed(_ok(ph.read4ByteTxRx(port, 1, ADDR_POS))) - 1024) <= 1


@PTY_RETRY
def test_sync_and_bulk_read_and_write(bus):
    dev, port, ph = bus
    _ok(ph.write1ByteTxRx(port, 1, ADDR_TORQUE, 1))
    sw = GroupSyncWrite(port, ph, ADDR_GOAL, 4)
    sw.addParam(1, list((300).to_bytes(4, "little")))
    assert sw.txPacket() == COMM_SUCCESS
    sr = GroupSyncRead(port, ph, ADDR_POS, 4)
    sr.addParam(1)
    assert sr.txRxPacket() == COMM_SUCCESS
    assert sr.isAvailable(1, ADDR_POS, 4) and sr.getData(1, ADDR_POS, 4) == 300
    bw = GroupBulkWrite(port, ph)
    bw.addParam(1, ADDR_GOAL, 4, list((700).to_bytes(4, "little")))
    assert bw.txPacket() == COMM_SUCCESS
    br = GroupBulkRead(port, ph)
    br.addParam(1, ADDR_GOAL, 20)  # Goal Position .. Present Position
    assert br.txRxPacket() == COMM_SUCCESS
    assert br.getData(1, ADDR_GOAL, 4) == 700 and br.getData(1, ADDR_POS, 4) == 700


def _raw_txrx(port, ph, dxl_id, inst, params=b""):
    """Send an arbitrary instruction with the SDK's own packet routine; (comm, error byte)."""
    tx = [0] * (len(params) + 10)
    tx[4], tx[5], tx[6], tx[7] = dxl_id, (len(params) + 3) & 0xFF, (len(params) + 3) >> 8, inst
    tx[8: 8 + len(params)] = list(params)
    _, comm, err = ph.txRxPacket(port, tx)
    return comm, err


@PTY_RETRY
@pytest.mark.parametrize("bus", [{"dynamics": "motor"}], indirect=True)
def test_every_status_error_code(bus):
    dev, port, ph = bus
    # 1 result fail: CLEAR (multi-turn) while moving
    _ok(ph.write1ByteTxRx(port, 1, ADDR_TORQUE, 1))
    _ok(ph.write4ByteTxRx(port, 1, ADDR_PROFILE_VEL, 20))
    _ok(ph.write4ByteTxRx(port, 1, ADDR_GOAL, 2000))
    assert ph.clearMultiTurn(port, 1) == (COMM_SUCCESS, P.ERR_RESULT_FAIL)
    # 2 instruction: an undefined instruction, and ACTION without REG_WRITE
    assert _raw_txrx(port, ph, 1, 0x7F) == (COMM_SUCCESS, P.ERR_INSTRUCTION)
    # 3 CRC: a READ whose CRC is damaged
    bad = bytearray(P.encode(1, P.READ, bytes([ADDR_POS, 0, 4, 0])))
    bad[-1] ^= 0x5A
    port.clearPort()
    port.writePort(bytes(bad))
    port.setPacketTimeout(11)
    rx, comm = ph.rxPacket(port, False)
    assert comm == COMM_SUCCESS and rx[8] == P.ERR_CRC
    # 4 data range: Torque Enable = 2
    assert ph.write1ByteTxRx(port, 1, ADDR_TORQUE, 2) == (COMM_SUCCESS, P.ERR_DATA_RANGE)
    # 5 data length: two bytes into the four-byte Goal Position
    assert ph.write2ByteTxRx(port, 1, ADDR_GOAL, 100) == (COMM_SUCCESS, P.ERR_DATA_LENGTH)
    # 6 data limit: a goal beyond Max Position Limit (4095)
    assert ph.write4ByteTxRx(port, 1, ADDR_GOAL, 5000) == (COMM_SUCCESS, P.ERR_DATA_LIMIT)
    # 7 access: a read-only item, and EEPROM while the torque is on
    assert ph.write2ByteTxRx(port, 1, 0, 1) == (COMM_SUCCESS, P.ERR_ACCESS)
    assert ph.write4ByteTxRx(port, 1, 48, 3000) == (COMM_SUCCESS, P.ERR_ACCESS)
    _ok(ph.write1ByteTxRx(port, 1, ADDR_TORQUE, 0))
    _ok(ph.write4ByteTxRx(port, 1, 48, 3000))  # EEPROM writable with the torque off
    assert _ok(ph.read4ByteTxRx(port, 1, 48)) == 3000
    assert dev.device.get("max_position_limit") == 3000


@PTY_RETRY
def test_action_without_reg_write_then_reg_write_and_action(bus):
    dev, port, ph = bus
    assert _raw_txrx(port, ph, 1, P.ACTION)[0] == COMM_SUCCESS  # the SDK does not read ACTION's reply
    port.setPacketTimeout(11)
    rx, comm = ph.rxPacket(port, False)  # ... so read it here: ACTION without REG_WRITE
    assert comm == COMM_SUCCESS and rx[8] == P.ERR_INSTRUCTION
    _ok(ph.write1ByteTxRx(port, 1, ADDR_TORQUE, 1))
    _ok(ph.regWriteTxRx(port, 1, ADDR_GOAL, 4, list((512).to_bytes(4, "little"))))
    assert _ok(ph.read1ByteTxRx(port, 1, 69)) == 1  # Registered Instruction
    assert _ok(ph.read4ByteTxRx(port, 1, ADDR_POS)) == 0  # not yet applied
    ph.action(port, 0xFE)  # broadcast ACTION: no reply
    assert _ok(ph.read4ByteTxRx(port, 1, ADDR_POS)) == 512
    assert _ok(ph.read1ByteTxRx(port, 1, 69)) == 0


@PTY_RETRY
def test_hardware_alert_bit_and_reboot_clears_it(bus):
    dev, port, ph = bus
    _ok(ph.write1ByteTxRx(port, 1, ADDR_TORQUE, 1))
    dev.device.trip_alert("overheating")
    model, comm, err = ph.ping(port, 1)
    assert comm == COMM_SUCCESS and err & P.ERRBIT_ALERT
    value, comm, err = ph.read1ByteTxRx(port, 1, ADDR_HW_ERR)
    assert value == 0x04 and err == P.ERRBIT_ALERT
    assert ph.read1ByteTxRx(port, 1, ADDR_TORQUE)[0] == 0  # overheating is in the Shutdown mask
    assert ph.read1ByteTxRx(port, 1, 146)[0] > 80  # Present Temperature above the limit
    assert ph.write1ByteTxRx(port, 1, ADDR_TORQUE, 1)[1] == P.ERR_RESULT_FAIL | P.ERRBIT_ALERT
    assert ph.reboot(port, 1) == (COMM_SUCCESS, P.ERRBIT_ALERT)  # replied before rebooting
    assert _ok(ph.read1ByteTxRx(port, 1, ADDR_HW_ERR)) == 0
    _ok(ph.write1ByteTxRx(port, 1, ADDR_TORQUE, 1))


@PTY_RETRY
@pytest.mark.parametrize("bus", [{"faults": FaultConfig(hardware_alert_at_deg=30.0)}], indirect=True)
def test_configured_alert_trips_when_the_angle_is_crossed(bus):
    dev, port, ph = bus
    _ok(ph.write1ByteTxRx(port, 1, ADDR_TORQUE, 1))
    # the ideal servo jumps at once, so the write's own status already carries the alert bit
    assert ph.write4ByteTxRx(port, 1, ADDR_GOAL, 512) == (COMM_SUCCESS, P.ERRBIT_ALERT)  # 45 deg
    value, comm, err = ph.read1ByteTxRx(port, 1, ADDR_HW_ERR)
    assert comm == COMM_SUCCESS and value == 0x20 and err == P.ERRBIT_ALERT


@PTY_RETRY
def test_status_return_level(bus):
    dev, port, ph = bus
    _ok(ph.write1ByteTxRx(port, 1, ADDR_SRL, 1))  # replied under the old level
    assert ph.write1ByteTxRx(port, 1, 65, 1)[0] == COMM_RX_TIMEOUT  # writes are silent now
    assert dev.device.get("led") == 1  # ... but executed
    assert _ok(ph.read1ByteTxRx(port, 1, 65)) == 1
    ph.write1ByteTxOnly(port, 1, ADDR_SRL, 0)
    time.sleep(0.01)
    assert ph.read1ByteTxRx(port, 1, 65)[1] == COMM_RX_TIMEOUT
    assert _ok(ph.ping(port, 1)) == 1020


@PTY_RETRY
def test_byte_stuffing_in_both_directions(bus):
    dev, port, ph = bus
    value = 0xFFFDFFFF  # -131073 in the Homing Offset: bytes FF FF FD FF
    _ok(ph.write4ByteTxRx(port, 1, ADDR_HOMING, value))
    assert dev.device.get("homing_offset") == -131073
    assert _ok(ph.read4ByteTxRx(port, 1, ADDR_HOMING)) == value  # the status packet was stuffed
    assert _signed(_ok(ph.read4ByteTxRx(port, 1, ADDR_POS))) == -131073  # present + homing offset


@PTY_RETRY
def test_factory_reset_and_id_change(bus):
    dev, port, ph = bus
    _ok(ph.write1ByteTxRx(port, 1, 7, 5))  # ID 5 (EEPROM, torque off)
    assert _ok(ph.ping(port, 5)) == 1020 and ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
    _ok(ph.write1ByteTxRx(port, 5, 65, 1))
    _ok(ph.factoryReset(port, 5, 0x01))  # keep ID
    assert _ok(ph.read1ByteTxRx(port, 5, 65)) == 0
    _ok(ph.factoryReset(port, 5, 0xFF))
    assert _ok(ph.ping(port, 1)) == 1020


@PTY_RETRY
@pytest.mark.parametrize("bus", [{"faults": FaultConfig(no_reply_at=[1], crc_error_at=[2],
                                                        drop_burst_at=[4], drop_burst_length=3)}],
                         indirect=True)
def test_injected_timeouts_crc_errors_and_bursts(bus):
    dev, port, ph = bus
    outcomes = [ph.read1ByteTxRx(port, 1, 65)[1] for _ in range(9)]
    assert outcomes == [COMM_SUCCESS, COMM_RX_TIMEOUT, COMM_RX_CORRUPT, COMM_SUCCESS,
                        COMM_RX_TIMEOUT, COMM_RX_TIMEOUT, COMM_RX_TIMEOUT, COMM_SUCCESS, COMM_SUCCESS]
    dev.device.inject("no-reply", 2)
    assert [ph.ping(port, 1)[1] for _ in range(3)] == [COMM_RX_TIMEOUT, COMM_RX_TIMEOUT, COMM_SUCCESS]


@PTY_RETRY
@pytest.mark.parametrize("bus", [{"faults": FaultConfig(port_lost_after=3)}], indirect=True)
def test_port_vanishes_mid_sweep(bus):
    import serial

    dev, port, ph = bus
    _ok(ph.write1ByteTxRx(port, 1, ADDR_TORQUE, 1))
    _ok(ph.write4ByteTxRx(port, 1, ADDR_GOAL, 57))
    _ok(ph.read4ByteTxRx(port, 1, ADDR_POS))
    with pytest.raises((serial.SerialException, OSError)):
        for _ in range(5):
            assert ph.read4ByteTxRx(port, 1, ADDR_POS)[1] != COMM_SUCCESS
    assert not dev.alive


@PTY_RETRY
def test_wrong_baud_rate_gets_no_status_packet(bus):
    dev, port, ph = bus
    assert port.setBaudRate(115200)
    assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
    assert port.setBaudRate(57600)
    assert _ok(ph.ping(port, 1)) == 1020


@PTY_RETRY
def test_fast_sync_read_and_fast_bulk_read(bus):
    dev, port, ph = bus
    _ok(ph.write1ByteTxRx(port, 1, ADDR_TORQUE, 1))
    _ok(ph.write4ByteTxRx(port, 1, ADDR_GOAL, 1234))
    sr = GroupSyncRead(port, ph, ADDR_POS, 4)
    sr.addParam(1)
    assert sr.fastSyncRead() == COMM_SUCCESS
    assert sr.getData(1, ADDR_POS, 4) == 1234
    br = GroupBulkRead(port, ph)
    br.addParam(1, ADDR_GOAL, 20)
    assert br.fastBulkRead() == COMM_SUCCESS
    assert br.getData(1, ADDR_GOAL, 4) == 1234 and br.getData(1, ADDR_POS, 4) == 1234

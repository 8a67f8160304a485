"""A Dynamixel X-series servo as a rotation stage, through `dynamixel_sdk` Protocol 2.0.

Angles (degrees at this interface): servo_deg = zero_offset_deg + gear_ratio * sample_deg, and
pulses = servo_deg * 4096 / 360 (0.088 deg per pulse). Present Position is a signed 32-bit value
that the SDK hands back unsigned; it is converted from two's complement here.

The port is the SDK's `PortHandler` (pyserial underneath); packets are written and read by this
driver (`rig.dxl_packets`), because the SDK's `rxPacket` takes a reply of the wrong length as the
answer to a READ: a reply that arrives after the timeout stays in the buffer and becomes the answer
to the next request (0xA1, the CRC byte of an earlier WRITE's reply, read as Hardware Error Status).

Every transaction goes through `_transact`, which
- drains whatever arrived unasked before it transmits (late replies, counted in `late_replies`);
- accepts a reply only when it is a status packet (instruction 0x55) from the configured ID, with a
  valid CRC and exactly the number of params the request asks for; everything else is discarded;
- after a failed attempt (no reply within `stage.timeout_s`, or a corrupt one) resynchronises the bus
  with a PING before retrying: replies come in the order of the requests, so once the PING's reply
  is in, no reply to an earlier request can still arrive (`_resync`);
- retries up to `retries` times with exponential backoff, then raises a transient RigError, or,
  when replies did arrive but late, a non-transient RigError(kind="late-reply") naming
  `stage.timeout_s` and the adapter's latency timer;
- turns a status packet whose alert bit (0x80) is set into RigError(kind="hardware-alert") naming the
  bits of Hardware Error Status (not transient; `gonio check-rig --reboot` or `reboot()` clears it);
- turns an OS error of the serial port (unplugged adapter, closed pty) into RigError(kind="port-lost").

A Present Position reading that differs from the previous one by exactly 4096 counts (one turn) is
read again: an XM430 firmware fault reports such jumps (DynamixelSDK#33).

A failed first PING is diagnosed with a broadcast PING (which IDs answer at this baud rate), and no
torque-off write is sent to a servo that never answered.

Baud rates: the SDK's `setBaudRate` knows a fixed list without 4 500 000 (X-series Baud Rate 7);
that rate is set through pyserial directly, which works where the adapter and its driver allow it.

`dynamixel_sdk` is imported lazily, in the constructor.
"""

from __future__ import annotations

import logging
import math
import os
import select
import threading
import time
from collections.abc import Callable
from typing import Any

from rig.config import DynamixelStageConfig
from rig.dxl_packets import INST_STATUS, StatusPacket, StatusParser, instruction
from rig.protocols import Clock, RigError

log = logging.getLogger(__name__)

PULSES_PER_REV = 4096
RPM_PER_VELOCITY_UNIT = 0.229  # Profile Velocity unit (rev/min)
RPM2_PER_ACCEL_UNIT = 214.577  # Profile Acceleration unit (rev/min^2)

# X-series control table: name -> (address, size in bytes)
MODEL_NUMBER = (0, 2)
FIRMWARE = (6, 1)
OPERATING_MODE = (11, 1)
MAX_POSITION_LIMIT = (48, 4)
MIN_POSITION_LIMIT = (52, 4)
TORQUE_ENABLE = (64, 1)
STATUS_RETURN_LEVEL = (68, 1)
HARDWARE_ERROR_STATUS = (70, 1)
PROFILE_ACCELERATION = (108, 4)
PROFILE_VELOCITY = (112, 4)
GOAL_POSITION = (116, 4)
MOVING = (122, 1)
PRESENT_POSITION = (132, 4)

MODE_POSITION, MODE_EXTENDED_POSITION = 3, 4
INST_PING, INST_READ, INST_WRITE, INST_REBOOT = 0x01, 0x02, 0x03, 0x08
BROADCAST_ID = 0xFE
# Resynchronising READs: address 0 (EEPROM: model number, model information, ...), 6 .. 45 bytes in
# turn. No other request of the driver has a reply of 5 or more params, and two fences of one length
# are 40 fences apart.
FENCE_ADDRESS, FENCE_LENGTHS = 0, tuple(range(6, 46))
# the rates dynamixel_sdk's PortHandler.setBaudRate accepts (port_handler.getCFlagBaud)
SDK_BAUDRATES = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600, 1000000,
                 1152000, 2000000, 2500000, 3000000, 3500000, 4000000)

MODEL_NAMES = {
    1000: "XH430-W350",
    1010: "XH430-W210",
    1020: "XM430-W350",
    1030: "XM430-W210",
    1040: "XH430-V350",
    1050: "XH430-V210",
    1060: "XL430-W250",
    1070: "XC430-W150",
    1080: "XC430-W240",
    1090: "2XL430-W250",
    1100: "XH540-W270",
    1110: "XH540-W150",
    1120: "XM540-W270",
    1130: "XM540-W150",
    1190: "XL330-M077",
    1200: "XL330-M288",
}

HARDWARE_ERROR_BITS = {
    0: "input voltage",
    2: "overheating",
    3: "motor encoder",
    4: "electrical shock",
    5: "overload",
}

STATUS_ERRORS = {
    1: "result fail",
    2: "instruction error",
    3: "CRC error",
    4: "data range error",
    5: "data length error",
    6: "data limit error",
    7: "access error",
}

ALERT_BIT = 0x80
BACKOFF_CAP_S = 0.5
REBOOT_WAIT_S = 0.2  # the servo answers REBOOT, then restarts; do not ping it mid-restart


def to_signed32(value: int) -> int:
    """Two's complement of a 32-bit unsigned register value (Present Position, Goal Position)."""
    value &= 0xFFFFFFFF
    return value - (1 << 32) if value & 0x80000000 else value


def to_unsigned32(value: int) -> int:
    """The 32-bit register representation of a signed integer."""
    return value & 0xFFFFFFFF


def hardware_error_names(status: int) -> list[str]:
    """Names of the bits set in Hardware Error Status (address 70)."""
    names = [name for bit, name in HARDWARE_ERROR_BITS.items() if status & (1 << bit)]
    unknown = status & ~sum(1 << b for b in HARDWARE_ERROR_BITS)
    if unknown:
        names.append(f"unknown bits 0x{unknown:02x}")
    return names


def latency_timer_ms(port: str) -> int | None:
    """The FTDI latency timer of a USB serial port in ms (None when the port is not a ttyUSB)."""
    name = os.path.basename(os.path.realpath(port))
    path = f"/sys/bus/usb-serial/devices/{name}/latency_timer"
    try:
        with open(path) as fh:
            return int(fh.read().strip())
    except (OSError, ValueError):
        return None


class DynamixelStage:
    """Stage protocol over a Dynamixel X-series servo in (extended) position mode.

    Connecting (in the constructor): open the port at the configured baud rate, ping, read model
    number and firmware, check the operating mode and Hardware Error Status, torque off, write
    Min/Max Position Limit (EEPROM, only when they differ) and the profile velocity/acceleration,
    torque on. Raises RigError on any failure, with the port closed again. A servo that reports a
    hardware alert at connect is rebooted first when `reboot_on_alert` (argument or config) is set.
    `trace=True` keeps every accepted reply in `trace` (to audit the driver against an emulator).
    """

    def __init__(self, cfg: DynamixelStageConfig, clock: Clock, reboot_on_alert: bool = False,
                 trace: bool = False) -> None:
        self.cfg = cfg
        self._reboot_on_alert = reboot_on_alert or cfg.reboot_on_alert
        self._clock = clock
        self._lock = threading.RLock()
        self._closed = False
        self._lost = False
        self._model_number = 0
        self._firmware = 0
        self._mode = MODE_POSITION
        self._velocity_units = 0
        self._accel_units = 0
        self._target_deg: float | None = None
        self.transactions = 0
        self.retries_done = 0
        self.late_replies = 0  # status packets discarded: late, for another ID, or of the wrong length
        self.corrupt_replies = 0
        self.resyncs = 0
        self.position_rereads = 0
        self._unsynced = False
        self._answered = False  # the servo answered at least once (so a torque-off write makes sense)
        self._parser = StatusParser()
        self._sent_at = 0.0
        self._sent_bytes = 0
        self.packets_sent = 0
        # with trace=True: (index of the request among packets_sent, accepted status packet), for audits
        self.trace: list[tuple[int, StatusPacket]] | None = [] if trace else None
        self._last_pulses: int | None = None
        self._target_pulses: int | None = None
        self._check_geometry()
        self._sdk = _import_sdk()
        self._port = self._sdk.PortHandler(cfg.port)
        self._port_errors = _port_error_types()
        self._latency_ms = latency_timer_ms(cfg.port)
        try:
            self._open()
            self._connect()
        except BaseException:
            self._release(torque_off=self._answered and not self._lost)
            raise

    # ------------------------------------------------------------------ geometry

    def _check_geometry(self) -> None:
        if self.cfg.min_deg >= self.cfg.max_deg:
            raise ValueError(
                f"stage.min_deg ({self.cfg.min_deg}) must be below stage.max_deg ({self.cfg.max_deg})"
            )

    def deg_to_pulses(self, sample_deg: float) -> int:
        """Servo pulses (4096 per turn) for a sample angle in degrees, rounded to whole pulses."""
        servo_deg = self.cfg.zero_offset_deg + self.cfg.gear_ratio * sample_deg
        return int(round(servo_deg * PULSES_PER_REV / 360.0))

    def pulses_to_deg(self, pulses: int) -> float:
        """Sample angle in degrees for a (signed) servo position in pulses."""
        servo_deg = pulses * 360.0 / PULSES_PER_REV
        return (servo_deg - self.cfg.zero_offset_deg) / self.cfg.gear_ratio

    # ------------------------------------------------------------------ connection

    def _open(self) -> None:
        try:
            opened = self._port.openPort()
        except self._port_errors as exc:
            self._lost = True
            raise RigError(f"stage: cannot open {self.cfg.port}: {exc}", kind="port-lost") from None
        if not opened:
            raise RigError(f"stage: cannot open {self.cfg.port}", kind="port-lost")
        self._set_baudrate(self.cfg.baudrate)
        if self._latency_ms is not None and self._latency_ms > 1:
            log.warning(
                "%s: FTDI latency timer is %d ms; set it to 1 ms for fast transactions "
                "(see README, 'Real hardware')",
                self.cfg.port,
                self._latency_ms,
            )

    def _set_baudrate(self, rate: int) -> None:
        """The SDK's setBaudRate for the rates it knows; pyserial directly for the others (4.5 Mbit/s)."""
        port = self.cfg.port
        if rate in SDK_BAUDRATES:
            if not self._port.setBaudRate(rate):
                raise RigError(f"stage: {port} refuses baud rate {rate}", kind="port-lost")
            return
        try:
            self._port.ser.baudrate = rate  # pyserial: a custom rate (termios2 BOTHER on Linux)
        except (ValueError, *self._port_errors) as exc:
            raise RigError(
                f"stage: {port} cannot run at stage.baudrate = {rate} ({exc}): dynamixel_sdk does not "
                "list this rate and the adapter or its driver refuses it through pyserial; use an "
                "adapter that supports it (e.g. U2D2, FTDI) or set the servo and stage.baudrate to "
                "4000000 or lower",
                kind="port-lost",
            ) from None
        self._port.baudrate = rate
        self._port.tx_time_per_byte = (1000.0 / rate) * 10.0

    def _connect(self) -> None:
        try:
            reply = self._transact("ping", INST_PING, n_reply=3, check_alert=False)
        except RigError as exc:
            if exc.kind in ("timeout", "crc", "late-reply"):
                raise self._diagnose_no_reply(exc) from None
            raise
        self._model_number = reply[0] | reply[1] << 8
        self._firmware = reply[2]
        if self._model_number not in MODEL_NAMES:
            log.warning(
                "stage: unknown Dynamixel model number %d; assuming the X-series table", self._model_number
            )
        self._ensure_status_replies()
        if self._reboot_on_alert and self._read(HARDWARE_ERROR_STATUS, check_alert=False):
            log.warning("stage: hardware alert present at connect; rebooting the servo")
            self._reboot_and_wait()
        self._check_hardware_error()
        self._mode = self._read(OPERATING_MODE)
        if self._mode not in (MODE_POSITION, MODE_EXTENDED_POSITION):
            raise RigError(
                f"stage: servo ID {self.cfg.id} is in operating mode {self._mode}; set it to 3 "
                "(position) or 4 (extended position) with Dynamixel Wizard",
                kind="wrong-mode",
            )
        lo, hi = self.deg_to_pulses(self.cfg.min_deg), self.deg_to_pulses(self.cfg.max_deg)
        if self._mode == MODE_POSITION and not (0 <= lo <= hi <= PULSES_PER_REV - 1):
            raise ValueError(
                f"stage: limits [{self.cfg.min_deg}, {self.cfg.max_deg}] deg map to pulses [{lo}, {hi}], "
                "outside 0..4095 of position mode; change stage.zero_offset_deg or stage.gear_ratio"
            )
        self._setup()

    def _diagnose_no_reply(self, exc: RigError) -> RigError:
        """Tell a too-short timeout, a wrong ID and a wrong baud rate apart (the first PING failed)."""
        sc = self.cfg
        where = f"on {sc.port} at {sc.baudrate} baud"
        if exc.kind == "late-reply":
            return RigError(
                f"stage: servo ID {sc.id} {where} answers, but later than stage.timeout_s = "
                f"{sc.timeout_s:g} s: raise it, or set the adapter's latency timer to 1 ms"
                f"{self._latency_hint()}",
                kind="late-reply",
            )
        ids = self._broadcast_ping(max(0.5, 3.0 * sc.timeout_s))
        if sc.id in ids:
            return RigError(
                f"stage: servo ID {sc.id} {where} answers a broadcast PING but not within stage.timeout_s = "
                f"{sc.timeout_s:g} s: raise it, or set the adapter's latency timer to 1 ms"
                f"{self._latency_hint()}",
                kind="late-reply",
            )
        if ids:
            listed = ", ".join(str(i) for i in ids)
            return RigError(
                f"stage: no reply from ID {sc.id} {where}; a broadcast PING finds ID {listed} at this baud "
                f"rate: set stage.id",
                kind="wrong-id",
            )
        return RigError(
            f"stage: nothing answers a broadcast PING {where}: check stage.baudrate (a new X-series servo "
            f"listens at 57600), that the servo is powered and wired, and that it speaks protocol 2.0 "
            f"({exc})",
            kind="no-servo",
        )

    def _ensure_status_replies(self) -> None:
        """Status Return Level 2 (a reply to every instruction), so that every write is confirmed.

        With level 0 or 1 the servo would not answer a WRITE, so level 2 is sent without waiting
        for a reply and read back (READ is answered at level 1; at level 0 nothing but PING is).
        """
        try:
            level = self._read(STATUS_RETURN_LEVEL, check_alert=False)
        except RigError as exc:
            if exc.kind != "timeout":
                raise
            level = 0  # the servo answered PING but not READ
        if level == 2:
            return
        address = STATUS_RETURN_LEVEL[0]
        with self._lock:
            try:
                self._send(INST_WRITE, address.to_bytes(2, "little") + bytes([2]))
            except self._port_errors as exc:
                self._lost = True
                raise RigError(f"stage: port {self.cfg.port} lost: {exc}", kind="port-lost") from None
        self._clock.sleep(0.002)
        if self._read(STATUS_RETURN_LEVEL, check_alert=False) != 2:
            raise RigError(
                f"stage: servo ID {self.cfg.id} keeps Status Return Level {level}", kind="servo-error"
            )
        log.info("stage: Status Return Level was %d, set to 2", level)

    def _setup(self) -> None:
        """Status replies on, torque off, write limits (EEPROM) and profiles, torque on."""
        self._ensure_status_replies()
        self._write(TORQUE_ENABLE, 0)
        if self._mode == MODE_POSITION:  # the servo ignores the limits in extended position mode
            lo, hi = self.deg_to_pulses(self.cfg.min_deg), self.deg_to_pulses(self.cfg.max_deg)
            if self._read(MIN_POSITION_LIMIT) != lo:
                self._write(MIN_POSITION_LIMIT, lo)
            if self._read(MAX_POSITION_LIMIT) != hi:
                self._write(MAX_POSITION_LIMIT, hi)
        servo_rpm = self.cfg.profile_velocity_deg_s * self.cfg.gear_ratio / 6.0
        self._velocity_units = max(1, int(round(servo_rpm / RPM_PER_VELOCITY_UNIT)))
        servo_rpm2 = self.cfg.profile_acceleration_deg_s2 * self.cfg.gear_ratio * 10.0
        self._accel_units = max(1, int(round(servo_rpm2 / RPM2_PER_ACCEL_UNIT)))
        self._write(PROFILE_ACCELERATION, self._accel_units)
        self._write(PROFILE_VELOCITY, self._velocity_units)
        self._write(TORQUE_ENABLE, 1)

    def _check_hardware_error(self) -> None:
        status = self._read(HARDWARE_ERROR_STATUS, check_alert=False)
        if status:
            raise self._alert(status, "connect")

    def _alert(self, status: int, what: str) -> RigError:
        names = ", ".join(hardware_error_names(status)) or "unknown"
        self._torque_off_quietly()
        return RigError(
            f"stage: hardware alert during {what} (Hardware Error Status 0x{status:02x}: {names}); "
            "fix the cause, then clear it with `gonio check-rig CONFIG --reboot` (or set "
            "stage.reboot_on_alert = true to reboot the servo when connecting)",
            kind="hardware-alert",
            transient=False,
        )

    # ------------------------------------------------------------------ transactions

    def _transact(self, what: str, inst: int, params: bytes = b"", n_reply: int = 0,
                  check_alert: bool = True) -> bytes:
        """Send one instruction to the servo and return the params of its status packet, with retries.

        A reply is accepted only when it is a status packet (0x55) from the configured ID with a valid
        CRC and exactly `n_reply` params; anything else that arrives is discarded and counted in
        `late_replies`. After a failed attempt the bus is resynchronised (`_resync`) before the retry.
        """
        if self._closed:
            raise RigError(f"stage: {what} on a closed stage", kind="closed")
        if self._lost:
            raise RigError(f"stage: {what}: port {self.cfg.port} was lost", kind="port-lost")
        last_kind, last_msg = "timeout", "no status packet"
        attempts = self.cfg.retries + 1
        late_before = self.late_replies
        with self._lock:
            for attempt in range(attempts):
                if attempt:
                    self.retries_done += 1
                    self._clock.sleep(min(BACKOFF_CAP_S, self.cfg.retry_backoff_s * 2 ** (attempt - 1)))
                self.transactions += 1
                try:
                    got = self._resync(ping=inst == INST_PING) if self._unsynced else None
                    if got is None:
                        self._send(inst, params)
                        got = self._receive(n_reply)
                except self._port_errors as exc:
                    self._lost = True
                    raise RigError(
                        f"stage: port {self.cfg.port} lost during {what}: {exc}", kind="port-lost"
                    ) from None
                finally:
                    self._port.is_using = False
                if not isinstance(got, StatusPacket):
                    self._unsynced = True  # a reply may still be on its way: resynchronise first
                    if not os.path.exists(self.cfg.port):
                        self._lost = True
                        raise RigError(f"stage: port {self.cfg.port} vanished during {what}",
                                       kind="port-lost")
                    last_kind, last_msg = ("crc", "corrupt status packet") if got == "crc" else (
                        "timeout", "no status packet")
                    continue
                self._answered = True
                if got.error & ALERT_BIT and check_alert:
                    status = self._read(HARDWARE_ERROR_STATUS, check_alert=False)
                    raise self._alert(status, what)
                number = got.error & 0x7F
                if number == 0:
                    return got.params
                name = STATUS_ERRORS.get(number, f"error {number}")
                if number == 3:
                    last_kind, last_msg = "crc", "servo reports a CRC error in the instruction"
                    continue
                kind = "out-of-range" if number in (4, 6) else "servo-error"
                raise RigError(f"stage: {what}: servo reports {name}", kind=kind, transient=False)
        late = self.late_replies - late_before
        if late:
            raise RigError(
                f"stage: {what}: no reply from ID {self.cfg.id} within stage.timeout_s = "
                f"{self.cfg.timeout_s:g} s in {attempts} attempts, and {late} status packet(s) came late "
                f"(discarded, never read as data): raise stage.timeout_s, or set the adapter's latency "
                f"timer to 1 ms{self._latency_hint()}",
                kind="late-reply",
                transient=False,
            )
        hint = ""
        if last_kind == "timeout":
            hint = (f" (no reply within stage.timeout_s = {self.cfg.timeout_s:g} s: raise it, or set the "
                    f"adapter's latency timer to 1 ms{self._latency_hint()})")
        raise RigError(
            f"stage: {what}: {last_msg} from ID {self.cfg.id} after {attempts} attempts{hint}",
            kind=last_kind,
            transient=True,
        )

    def _latency_hint(self) -> str:
        if self._latency_ms is None:
            return ""
        return f"; {self.cfg.port}'s latency timer is {self._latency_ms} ms"

    def _resync(self, ping: bool = False) -> str | None:
        """Ask a fence question and wait for its answer, discarding everything before it.

        A servo answers in the order it was asked, so once the fence's reply is in, every reply to an
        earlier request has arrived (and was discarded) or will never come. The fence is a READ at
        address 0 whose length goes round 6 .. 45 bytes: no other request of this driver has a reply
        that long, and a late reply to an earlier fence (which would only prove that the requests
        before *that* fence were answered) has another length unless it is 40 fences old, i.e. later
        than 40 timeouts. Before a PING (when the Status
        Return Level may still be 0, which answers PING only) the fence is a PING: PING replies carry
        constants (model number, firmware), so any of them answers a PING truly.
        Returns None once in step, else why not ("timeout" or "crc").
        """
        length = FENCE_LENGTHS[self.resyncs % len(FENCE_LENGTHS)]
        self.resyncs += 1
        if ping:
            self._send(INST_PING)
            got = self._receive(3)
        else:
            self._send(INST_READ, FENCE_ADDRESS.to_bytes(2, "little") + length.to_bytes(2, "little"))
            got = self._receive(length)
        if isinstance(got, StatusPacket):
            self._unsynced = False
            return None
        return got or "timeout"

    def _send(self, inst: int, params: bytes = b"", dxl_id: int | None = None) -> None:
        """Drain what is waiting (late bytes), then write one instruction packet."""
        self._drain()
        packet = instruction(self.cfg.id if dxl_id is None else dxl_id, inst, params)
        self._port.is_using = False
        written = self._port.writePort(packet)
        if written != len(packet):
            raise OSError(f"wrote {written} of {len(packet)} bytes")
        self._sent_at = time.monotonic()
        self._sent_bytes = len(packet)
        self.packets_sent += 1

    def _deadline(self, reply_bytes: int) -> float:
        """When a reply of `reply_bytes` bytes is overdue: stage.timeout_s after the request went out,
        plus the time both packets take on the wire at the configured baud rate."""
        wire = (self._sent_bytes + reply_bytes) * 10.0 / self.cfg.baudrate
        return self._sent_at + wire + self.cfg.timeout_s

    def _receive(self, n_reply: int) -> StatusPacket | str | None:
        """The status packet answering the last request, "crc" for a corrupt packet, None on timeout."""
        deadline = self._deadline(11 + n_reply)
        while True:
            for pkt in self._parser.packets():
                if pkt is None:
                    self.corrupt_replies += 1
                    return "crc"
                if pkt.answers(self.cfg.id, n_reply):
                    if self.trace is not None:
                        self.trace.append((self.packets_sent - 1, pkt))
                    return pkt
                self.late_replies += 1  # a late reply to an earlier request, or another ID's
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._parser.feed(self._read_port(left))

    def _read_port(self, wait_s: float) -> bytes:
        ser = self._port.ser
        n = ser.in_waiting
        if not n and wait_s > 0:
            select.select([ser.fileno()], [], [], min(wait_s, 0.05))
            n = ser.in_waiting
        return ser.read(n) if n else b""

    def _drain(self) -> None:
        """Read and discard everything that has arrived unasked (late replies); count the packets."""
        while True:
            data = self._read_port(0.0)
            if not data:
                break
            self._parser.feed(data)
        for pkt in self._parser.packets():
            if pkt is None:
                self.corrupt_replies += 1
            self.late_replies += 1

    def _broadcast_ping(self, listen_s: float) -> list[int]:
        """IDs that answer a broadcast PING at this baud rate within `listen_s` seconds."""
        ids: set[int] = set()
        with self._lock:
            try:
                self._send(INST_PING, dxl_id=BROADCAST_ID)
                deadline = time.monotonic() + listen_s
                while (left := deadline - time.monotonic()) > 0:
                    self._parser.feed(self._read_port(left))
                    for pkt in self._parser.packets():
                        if pkt is not None and pkt.inst == INST_STATUS and len(pkt.params) == 3:
                            ids.add(pkt.dxl_id)
            except self._port_errors:
                pass
        return sorted(ids)

    def _read(self, item: tuple[int, int], check_alert: bool = True) -> int:
        address, size = item
        params = address.to_bytes(2, "little") + size.to_bytes(2, "little")
        data = self._transact(f"read address {address}", INST_READ, params, n_reply=size,
                              check_alert=check_alert)
        return int.from_bytes(data, "little")

    def _write(self, item: tuple[int, int], value: int, check_alert: bool = True) -> None:
        address, size = item
        data = (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")
        self._transact(f"write address {address}", INST_WRITE, address.to_bytes(2, "little") + data,
                       check_alert=check_alert)

    def _torque_off_quietly(self) -> None:
        if self._lost or self._closed:
            return
        try:
            self._torque_off()
        except RigError as exc:
            log.warning("stage: torque off failed: %s", exc)

    def _torque_off(self) -> None:
        """Torque off: one WRITE sent at once, whatever state the link is in (the servo executes it
        even when its reply comes late), then the confirmed WRITE."""
        with self._lock:
            try:
                if not (self._closed or self._lost):
                    self._send(INST_WRITE, TORQUE_ENABLE[0].to_bytes(2, "little") + b"\x00")
            except self._port_errors:
                pass  # the confirmed write below reports the lost port
            self._unsynced = True  # that WRITE's reply is now on its way
        self._write(TORQUE_ENABLE, 0, check_alert=False)

    # ------------------------------------------------------------------ Stage protocol

    def limits(self) -> tuple[float, float]:
        """(min_deg, max_deg) of the sample angle, as written into the servo's position limits."""
        return (self.cfg.min_deg, self.cfg.max_deg)

    def enable(self, on: bool) -> None:
        """Torque on (True) or off (False)."""
        self._guarded(lambda: self._write(TORQUE_ENABLE, 1) if on else self._torque_off())

    def move_to(self, angle_deg: float) -> None:
        """Write Goal Position for a sample angle; RigError(kind="out-of-range") beyond the limits."""
        if not math.isfinite(angle_deg) or not (
            self.cfg.min_deg - 1e-9 <= angle_deg <= self.cfg.max_deg + 1e-9
        ):
            raise RigError(
                f"stage: target {angle_deg} deg lies outside the limits [{self.cfg.min_deg}, "
                f"{self.cfg.max_deg}] deg",
                kind="out-of-range",
            )
        pulses = self.deg_to_pulses(angle_deg)
        self._guarded(lambda: self._write(GOAL_POSITION, to_unsigned32(pulses)))
        self._target_deg = angle_deg
        self._target_pulses = pulses

    def angle(self) -> float:
        """Present Position as a sample angle in degrees (signed, two's complement decoded)."""
        return self.pulses_to_deg(self._guarded(self._present_pulses))

    def _present_pulses(self) -> int:
        """Present Position; a reading exactly one turn (4096) off the previous one is read again.

        The first re-read that is not a one-turn jump is used. A jump that stays on every re-read is
        accepted only when it brings the reading closer to the commanded goal (a move of one servo
        turn between two readings); otherwise RigError(kind="position-jump").
        """
        raw = to_signed32(self._read(PRESENT_POSITION))
        last = self._last_pulses
        if last is not None and abs(raw - last) == PULSES_PER_REV:
            for _ in range(self.cfg.retries + 1):
                self.position_rereads += 1
                raw = to_signed32(self._read(PRESENT_POSITION))
                if abs(raw - last) != PULSES_PER_REV:
                    break
            else:
                goal = self._target_pulses
                if goal is None or abs(goal - raw) >= abs(goal - last):
                    raise RigError(
                        f"stage: Present Position of ID {self.cfg.id} jumped by one turn ({last} -> {raw} "
                        f"pulses) and stayed there on {self.cfg.retries + 1} re-reads (a known XM430 "
                        "firmware fault); reboot the servo (`gonio check-rig CONFIG --reboot`)",
                        kind="position-jump",
                    )
        self._last_pulses = raw
        return raw

    def is_moving(self) -> bool:
        """The servo's Moving flag (address 122)."""
        return bool(self._guarded(lambda: self._read(MOVING)))

    def max_speed_deg_s(self) -> float:
        """The profile velocity actually written, as a sample speed in deg/s."""
        return self._velocity_units * RPM_PER_VELOCITY_UNIT * 6.0 / self.cfg.gear_ratio

    def hardware_error_status(self) -> int:
        """Hardware Error Status (address 70): 0 when healthy."""
        return self._guarded(lambda: self._read(HARDWARE_ERROR_STATUS, check_alert=False))

    def position_limits_pulses(self) -> tuple[int, int]:
        """(Min, Max) Position Limit as stored in the servo's EEPROM."""
        return self._guarded(lambda: (self._read(MIN_POSITION_LIMIT), self._read(MAX_POSITION_LIMIT)))

    def reboot(self) -> None:
        """REBOOT the servo (clears a hardware alert), wait for it to answer, set it up again."""
        self._guarded(self._reboot_and_wait)
        self._guarded(self._check_hardware_error)
        self._guarded(self._setup)

    def _reboot_and_wait(self) -> None:
        self._transact("reboot", INST_REBOOT, check_alert=False)
        self._last_pulses = None  # a reboot clears the turn count
        self._clock.sleep(REBOOT_WAIT_S)
        deadline = self._clock.now() + self.cfg.reboot_timeout_s
        while True:
            try:
                self._transact("ping after reboot", INST_PING, n_reply=3, check_alert=False)
                break
            except RigError as exc:
                if not exc.transient or self._clock.now() >= deadline:
                    raise
                self._clock.sleep(0.05)

    def identity(self) -> dict[str, Any]:
        """Model number and name, firmware, port, ID, baud rate, gear ratio, zero offset."""
        return {
            "backend": "dynamixel",
            "model_number": self._model_number,
            "model_name": MODEL_NAMES.get(self._model_number, f"unknown ({self._model_number})"),
            "firmware": self._firmware,
            "port": self.cfg.port,
            "id": self.cfg.id,
            "baudrate": self.cfg.baudrate,
            "protocol": 2.0,
            "operating_mode": self._mode,
            "gear_ratio": self.cfg.gear_ratio,
            "zero_offset_deg": self.cfg.zero_offset_deg,
            "latency_timer_ms": self._latency_ms,
        }

    def link_counts(self) -> dict[str, int]:
        """Transactions, retries, resynchronising PINGs, late/foreign and corrupt status packets
        discarded, Present Position re-reads (one-turn jumps)."""
        return {"transactions": self.transactions, "retries": self.retries_done, "resyncs": self.resyncs,
                "late_replies": self.late_replies, "corrupt_replies": self.corrupt_replies,
                "position_rereads": self.position_rereads}

    def close(self) -> None:
        """Torque off (where the port still answers) and close the port; safe to call twice."""
        if self._closed:
            return
        self._release(torque_off=self._answered and not self._lost)

    def __enter__(self) -> DynamixelStage:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ internals

    def _guarded(self, fn: Callable[[], Any]) -> Any:
        """Run fn; on Ctrl-C turn the torque off before re-raising (an abort path)."""
        try:
            return fn()
        except KeyboardInterrupt:
            self._port.is_using = False
            self._torque_off_quietly()
            raise

    def _release(self, torque_off: bool) -> None:
        if torque_off and not self._closed:
            self._torque_off_quietly()
        self._closed = True
        self._port.is_using = False
        try:
            if self._port.is_open:
                self._port.closePort()
        except self._port_errors:
            pass


def _import_sdk() -> Any:
    try:
        import dynamixel_sdk
    except ImportError as exc:  # pragma: no cover - the SDK is a project dependency
        raise RigError(f"stage: dynamixel_sdk is not installed ({exc})", kind="missing-sdk") from None
    return dynamixel_sdk


def _port_error_types() -> tuple[type[BaseException], ...]:
    errors: list[type[BaseException]] = [OSError]
    try:
        import termios

        errors.append(termios.error)
    except ImportError:  # pragma: no cover - not POSIX
        pass
    return tuple(errors)

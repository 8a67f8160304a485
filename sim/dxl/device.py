"""One Dynamixel X-series device: executes Protocol 2.0 instruction packets against a simulated servo.

`DxlDevice.handle(packet)` returns the status packet to send back (already stuffed and CRC'd) or
None. It honours the Status Return Level (0: PING only, 1: PING and reads, 2: all), the EEPROM lock
(addresses 0-63 writable only with the torque off), the item ranges (data range error), the
position limits for Goal Position in position mode (data limit error), partial item writes (data
length error), read-only and undefined addresses (access error), unknown instructions and ACTION
without REG_WRITE (instruction error), CLEAR while moving (result fail) and sets bit 7 of the error
byte while the Hardware Error Status is non-zero.

Positions: Present Position = raw encoder pulses + Homing Offset - (turns cleared by CLEAR/REBOOT
x 4096). Goal Position in operating mode 3 (position) must lie within [Min, Max] Position Limit;
mode 4 (extended position) accepts +-1,048,575. Other operating modes are stored but their goals
(velocity, current, PWM) do not drive the servo. The time-based profile (Drive Mode bit 2) is not
emulated. FAST_SYNC_READ / FAST_BULK_READ (0x8A, 0x9A) answer as the only device on the bus: one
status packet from ID 0xFE holding [ERR, ID, data] (its packet CRC is the device's CRC field).

Broadcast instructions are executed without a status packet: WRITE, REG_WRITE, ACTION, CLEAR,
REBOOT and FACTORY_RESET 0x01/0x02; a broadcast FACTORY_RESET 0xFF (reset everything, ID included) is
ignored, as firmware 42 and later do (e-Manual, protocol 2.0, Factory Reset).

Indirect addressing (e-Manual control table, X series): Indirect Address 1-28 (168-223, 2 bytes
each, factory values 224-251) and 29-56 (578-633, factory values 634-661) hold RAM addresses 64-661;
Indirect Data 1-28 (224-251) and 29-56 (634-661) read and write the bytes they point to, as one
read or write per run of consecutive target addresses (so a 4-byte item mapped to four consecutive
Indirect Data bytes is read at once and written whole). Indirect Addresses are writable only with
the torque off, as the ROBOTIS SDK's indirect-address example states.

Fault injection (`FaultConfig`, drawn per reply the device would send): no reply, corrupted CRC,
bursts of dropped replies, port lost (`port_lost` is set and the pty server closes the port).
Late replies (`ReplyDelay`, by reply number): the pty server sends the reply `delay_s` later than
its Return Delay Time; replies still leave in order. At run time: `inject(kind, n)` ("no-reply",
"crc", "port-lost", "position-jump": the next n Present Position readings are one turn, 4096
pulses, too high, like the XM430 firmware fault of DynamixelSDK#33), `delay_next(n, delay_s)`,
`trip_alert(kind)`. `true_position_pulses()` is the servo's position without any injected fault.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any

from rig.protocols import Clock
from sim.config import FaultConfig
from sim.dxl import packet as P
from sim.dxl.control_table import (
    ACCEL_UNIT_DEG_S2,
    BAUD_RATES,
    CURRENT_UNIT_A,
    EEPROM_END,
    RETURN_DELAY_UNIT_S,
    TABLE_SIZE,
    VELOCITY_UNIT_DEG_S,
    Item,
    Model,
    indirect_slot,
)
from sim.motor import ALERT_BITS, PULSES_PER_TURN, IdealServo, MotorServo
from sim.stage import TransactionFaults

_CLEAR_PARAMS = bytes([0x01, 0x44, 0x58, 0x4C, 0x22])
_READS = (P.READ, P.SYNC_READ, P.BULK_READ)
_PRESENT_POSITION = (132, 4)


@dataclass(frozen=True)
class ReplyDelay:
    """Replies numbered `first` .. `first + count - 1` (0 = the first status packet the device sends;
    `count` None = every reply from `first` on) leave `delay_s` seconds late."""

    delay_s: float
    first: int = 0
    count: int | None = None

    def applies(self, n: int) -> bool:
        """Whether reply number n is late."""
        return n >= self.first and (self.count is None or n < self.first + self.count)


class DxlDevice:
    """The control table and instruction set of one X-series servo on the bus."""

    def __init__(self, model: Model, servo: IdealServo | MotorServo, clock: Clock, dxl_id: int = 1,
                 baudrate: int = 57600, faults: FaultConfig | None = None,
                 late: list[ReplyDelay] | None = None) -> None:
        if not 0 <= dxl_id <= 252:
            raise ValueError(f"Dynamixel ID must be 0..252, got {dxl_id}")
        bauds = {v: k for k, v in BAUD_RATES.items()}
        if baudrate not in bauds:
            raise ValueError(f"baud rate {baudrate} is not an X-series rate ({', '.join(map(str, bauds))})")
        self.model = model
        self.servo = servo
        self.clock = clock
        self.faults = TransactionFaults(faults or FaultConfig())
        self.lock = threading.RLock()
        self._at = model.item_at()
        self._items = {it.name: it for it in model.items}
        self.mem = bytearray(TABLE_SIZE)
        self._reset(keep=())
        self._store("id", dxl_id)
        self._store("baud_rate", bauds[baudrate])
        self.pending: tuple[int, bytes] | None = None
        self.turn_offset = 0
        self.port_lost = False
        self.late = list(late or [])
        self._late_next: list[float] = []
        self._jumps = 0
        self.last_delay_s = 0.0  # extra delay of the reply `handle` returned last (for the pty server)
        # (index of the received packet, reply sent, its extra delay in s), when a list: for tests
        self.reply_log: list[tuple[int, bytes, float]] | None = None
        self.counts: dict[str, int] = {"packets": 0, "replies": 0, "crc_errors_received": 0,
                                       "late_replies": 0, "position_jumps": 0}
        self._apply_all()

    # --- stored values ----------------------------------------------------------------------
    def _store(self, name: str, value: int) -> None:
        it = self._items[name]
        self.mem[it.addr: it.addr + it.size] = it.encode(value)

    def get(self, name: str) -> int:
        """A control-table value by item name (live items are computed now)."""
        with self.lock:
            it = self._items[name]
            return it.decode(self.read_bytes(it.addr, it.size))

    @property
    def dxl_id(self) -> int:
        """Present ID."""
        return self.mem[7]

    @property
    def baudrate(self) -> int:
        """Present baud rate in bit/s."""
        return BAUD_RATES[self.mem[8]]

    @property
    def return_delay_s(self) -> float:
        """Return Delay Time in seconds (2 us units)."""
        return self.mem[9] * RETURN_DELAY_UNIT_S

    def _reset(self, keep: tuple[str, ...], ram_only: bool = False) -> None:
        saved = {name: self._stored(name) for name in keep}
        for it in self.model.items:
            if ram_only and it.eeprom:
                continue
            if not it.live:
                self.mem[it.addr: it.addr + it.size] = it.encode(it.default)
        for name, value in saved.items():
            self._store(name, value)

    def _stored(self, name: str) -> int:
        it = self._items[name]
        return it.decode(bytes(self.mem[it.addr: it.addr + it.size]))

    def _apply_all(self) -> None:
        s = self.servo
        s.set_profile(self._stored("profile_velocity") * VELOCITY_UNIT_DEG_S,
                      self._stored("profile_acceleration") * ACCEL_UNIT_DEG_S2)
        s.set_gains(self._stored("position_p_gain"), self._stored("position_i_gain"),
                    self._stored("position_d_gain"))
        s.shutdown_mask = self._stored("shutdown")
        s.moving_threshold_deg_s = self._stored("moving_threshold") * VELOCITY_UNIT_DEG_S
        self._store("goal_position", self._present_position())

    # --- live values ------------------------------------------------------------------------
    def _present_position(self) -> int:
        return self.servo.present_pulses() - self.turn_offset + self._stored("homing_offset")

    def _live(self) -> dict[str, int]:
        s = self.servo
        s.advance()
        err = s.hardware_error
        stall_current = s.motor.supply_v / s.motor.resistance_ohm if isinstance(s, MotorServo) else 1.0
        current = s.current_a()
        kind = getattr(s, "profile_kind", 0)
        status = int(s.in_position()) | (int(s.profile_ongoing()) << 1) | (kind << 4)
        load_or_current = (round(current / CURRENT_UNIT_A) if "present_current" in self._items
                           else round(1000.0 * current / stall_current))
        return {
            "registered_instruction": int(self.pending is not None),
            "hardware_error_status": err,
            "realtime_tick": int(self.clock.now() * 1000.0) % 32768,
            "moving": int(s.moving()),
            "moving_status": status,
            "present_pwm": round(s.pwm()),
            "present_current": load_or_current,
            "present_load": load_or_current,
            "present_velocity": round(s.velocity_deg_s() / VELOCITY_UNIT_DEG_S),
            "present_position": self._present_position(),
            "velocity_trajectory": round(s.reference_velocity_deg_s() / VELOCITY_UNIT_DEG_S),
            "position_trajectory": (round(s.reference_pulses()) - self.turn_offset
                                    + self._stored("homing_offset")),
            "present_input_voltage": 90 if err & ALERT_BITS["input-voltage"] else 120,
            "present_temperature": (self._stored("temperature_limit") + 1
                                    if err & ALERT_BITS["overheating"] else 35),
        }

    def true_position_pulses(self) -> int:
        """Present Position as the servo really is (no injected reading fault)."""
        with self.lock:
            self.servo.advance()
            return self._present_position()

    def read_bytes(self, addr: int, length: int) -> bytes:
        """`length` bytes of the table from `addr`, live items evaluated once, gaps as 0; Indirect
        Data bytes are read from the addresses they point to."""
        with self.lock:
            out = bytearray(self._read_direct(addr, length))
            for start, target, n in self._indirect_runs(addr, length):
                out[start - addr: start - addr + n] = self._read_direct(target, n)
            p_addr, p_size = _PRESENT_POSITION
            if self._jumps and addr <= p_addr and p_addr + p_size <= addr + length:
                self._jumps -= 1
                self.counts["position_jumps"] += 1
                it = self._items["present_position"]
                value = it.decode(bytes(out[p_addr - addr: p_addr - addr + p_size])) + PULSES_PER_TURN
                out[p_addr - addr: p_addr - addr + p_size] = it.encode(value)
            return bytes(out)

    def _indirect_runs(self, addr: int, length: int) -> list[tuple[int, int, int]]:
        """(data address, target address, byte count) for the Indirect Data bytes in addr..addr+length,
        merged into runs of consecutive data addresses pointing at consecutive targets."""
        runs: list[list[int]] = []
        for a in range(addr, addr + length):
            slot = indirect_slot(a)
            if slot is None:
                continue
            target = self._stored_at(slot)
            if runs and runs[-1][0] + runs[-1][2] == a and runs[-1][1] + runs[-1][2] == target:
                runs[-1][2] += 1
            else:
                runs.append([a, target, 1])
        return [(a, t, n) for a, t, n in runs]

    def _stored_at(self, addr: int) -> int:
        return self.mem[addr] | self.mem[addr + 1] << 8

    def _read_direct(self, addr: int, length: int) -> bytes:
        with self.lock:
            self.servo.advance()
            self._store("torque_enable", int(self.servo.torque))
            span = self._at[addr: addr + length]
            live = self._live() if any(it is not None and it.live for it in span) else {}
            out = bytearray(self.mem[addr: addr + length])
            done: set[str] = set()
            for a in range(addr, addr + length):
                it = self._at[a]
                if it is None or not it.live or it.name in done:
                    continue
                done.add(it.name)
                raw = it.encode(max(it.lo, min(it.hi, live[it.name])))
                for j in range(it.size):
                    if addr <= it.addr + j < addr + length:
                        out[it.addr + j - addr] = raw[j]
            return bytes(out)

    # --- writes -----------------------------------------------------------------------------
    def _check_write(self, addr: int, data: bytes) -> tuple[int, list[tuple[Item, int]]]:
        """(error number, [(item, value)]) for a write of `data` at `addr`."""
        end = addr + len(data)
        if not data or end > TABLE_SIZE:
            return P.ERR_ACCESS, []
        items: list[Item] = []
        for a in range(addr, end):
            it = self._at[a]
            if it is None:
                return P.ERR_ACCESS, []
            if not items or items[-1] is not it:
                items.append(it)
        if items[0].addr < addr or items[-1].addr + items[-1].size > end:
            return P.ERR_DATA_LENGTH, []
        torque = self._stored("torque_enable") == 1
        writes = []
        for it in items:
            if it.access != "RW" or ((it.eeprom or it.name.startswith("indirect_address")) and torque):
                return P.ERR_ACCESS, []
            value = it.decode(data[it.addr - addr: it.addr - addr + it.size])
            if not it.valid(value):
                return P.ERR_DATA_RANGE, []
            writes.append((it, value))
        pending = {it.name: v for it, v in writes}
        limit = self._limit_error(pending)
        if limit:
            return limit, []
        return 0, writes

    def _limit_error(self, new: dict[str, int]) -> int:
        def val(name: str) -> int:
            return new.get(name, self._stored(name)) if name in self._items else 0

        if "goal_position" in new and val("operating_mode") == 3:
            if not val("min_position_limit") <= new["goal_position"] <= val("max_position_limit"):
                return P.ERR_DATA_LIMIT
        if "goal_velocity" in new and abs(new["goal_velocity"]) > val("velocity_limit"):
            return P.ERR_DATA_LIMIT
        if "goal_pwm" in new and abs(new["goal_pwm"]) > val("pwm_limit"):
            return P.ERR_DATA_LIMIT
        if "goal_current" in new and abs(new["goal_current"]) > val("current_limit"):
            return P.ERR_DATA_LIMIT
        return 0

    def _apply(self, writes: list[tuple[Item, int]]) -> int:
        s = self.servo
        for it, value in writes:
            if it.name == "torque_enable":
                if value and s.hardware_error & s.shutdown_mask:
                    return P.ERR_RESULT_FAIL  # shut down by a hardware alert: reboot first
                s.set_torque(bool(value))
                if value:
                    self._store("goal_position", self._present_position())
                self._store("torque_enable", int(s.torque))
                continue
            self._store(it.name, value)
            if it.name == "goal_position":
                if self._stored("operating_mode") in (3, 4):
                    s.set_goal_pulses(value - self._stored("homing_offset") + self.turn_offset)
            elif it.name in ("profile_velocity", "profile_acceleration"):
                s.set_profile(self._stored("profile_velocity") * VELOCITY_UNIT_DEG_S,
                              self._stored("profile_acceleration") * ACCEL_UNIT_DEG_S2)
            elif it.name in ("position_p_gain", "position_i_gain", "position_d_gain"):
                s.set_gains(self._stored("position_p_gain"), self._stored("position_i_gain"),
                            self._stored("position_d_gain"))
            elif it.name == "shutdown":
                s.shutdown_mask = value
            elif it.name == "moving_threshold":
                s.moving_threshold_deg_s = value * VELOCITY_UNIT_DEG_S
        return 0

    def write_bytes(self, addr: int, data: bytes) -> int:
        """Validate and apply a write; returns the error number (0 = success). Bytes written to
        Indirect Data go to the addresses they point to, one write per run of consecutive targets."""
        with self.lock:
            self.servo.advance()
            data = bytes(data)
            runs = self._indirect_runs(addr, len(data))
            direct: list[tuple[int, bytearray]] = []  # runs of ordinary bytes sharing the packet
            for a in range(addr, addr + len(data)):
                if indirect_slot(a) is not None:
                    continue
                if direct and direct[-1][0] + len(direct[-1][1]) == a:
                    direct[-1][1].append(data[a - addr])
                else:
                    direct.append((a, bytearray([data[a - addr]])))
            if not runs:
                err, writes = self._check_write(addr, data)
                return err or self._apply(writes)
            checked = []
            for start, target, n in runs:
                err, writes = self._check_write(target, data[start - addr: start - addr + n])
                if err:
                    return err
                checked.append(writes)
            for a, chunk in direct:
                err, writes = self._check_write(a, bytes(chunk))
                if err:
                    return err
                checked.append(writes)
            for writes in checked:
                err = self._apply(writes)
                if err:
                    return err
            return 0

    # --- faults at run time -----------------------------------------------------------------
    def inject(self, kind: str, n: int = 1) -> None:
        """Make the next n replies fail ("no-reply", "crc", "port-lost"), or the next n Present
        Position readings jump by one turn ("position-jump")."""
        with self.lock:
            if kind == "position-jump":
                self._jumps += n
            else:
                self.faults.force(kind, n)

    def delay_next(self, n: int, delay_s: float) -> None:
        """Send the next n replies `delay_s` seconds late."""
        with self.lock:
            self._late_next.extend([delay_s] * n)

    def _reply_delay(self) -> float:
        """Extra delay of the reply about to be sent (reply number counts["replies"])."""
        n = self.counts["replies"]
        extra = self._late_next.pop(0) if self._late_next else 0.0
        for rule in self.late:
            if rule.applies(n):
                extra = max(extra, rule.delay_s)
        return extra

    def trip_alert(self, kind: str = "overload") -> None:
        """Latch a hardware alert now (overload, overheating, input-voltage, ...)."""
        if kind not in ALERT_BITS:
            raise ValueError(f"unknown hardware alert {kind!r}; expected one of {', '.join(ALERT_BITS)}")
        with self.lock:
            self.servo.advance()
            self.servo.trip_alert(ALERT_BITS[kind])
            self._store("torque_enable", int(self.servo.torque))

    # --- instruction dispatch ---------------------------------------------------------------
    def handle(self, pkt: P.Packet) -> bytes | None:
        """Execute one received packet; the status packet to send back, or None."""
        with self.lock:
            self.counts["packets"] += 1
            my_id = self.dxl_id
            if pkt.dxl_id not in (my_id, P.BROADCAST_ID):
                return None
            srl = self._stored("status_return_level")
            self.servo.advance()
            if not pkt.crc_ok:
                self.counts["crc_errors_received"] += 1
                reply = self._status(P.ERR_CRC) if pkt.dxl_id == my_id and srl == 2 else None
            else:
                reply = self._dispatch(pkt, my_id, srl)
            self._store("torque_enable", int(self.servo.torque))
            if reply is None:
                return None
            fault = self.faults.draw()
            if fault == "port-lost":
                self.port_lost = True
                return None
            if fault == "no-reply":
                return None
            if fault == "crc":
                reply = reply[:-1] + bytes([reply[-1] ^ 0xA5])
            self.last_delay_s = self._reply_delay()
            self.counts["late_replies"] += self.last_delay_s > 0
            self.counts["replies"] += 1
            if self.reply_log is not None:
                self.reply_log.append((self.counts["packets"] - 1, reply, self.last_delay_s))
            return reply

    def _status(self, error: int, params: bytes = b"", dxl_id: int | None = None) -> bytes:
        if self.servo.hardware_error:
            error |= P.ERRBIT_ALERT
        return P.status(self.dxl_id if dxl_id is None else dxl_id, error, params)

    def _dispatch(self, pkt: P.Packet, my_id: int, srl: int) -> bytes | None:
        inst, prm, unicast = pkt.inst, pkt.params, pkt.dxl_id == my_id
        if inst == P.PING:
            return self._status(0, self.mem[0:2] + self.mem[6:7])
        if inst in (P.SYNC_READ, P.BULK_READ, P.SYNC_WRITE, P.BULK_WRITE, P.FAST_SYNC_READ, P.FAST_BULK_READ):
            if unicast:
                return self._status(P.ERR_INSTRUCTION) if srl == 2 else None
            return self._group(inst, prm, my_id, srl)
        if not unicast:  # executed, never answered; a broadcast FACTORY_RESET 0xFF is ignored
            if inst == P.FACTORY_RESET and bytes(prm) == b"\xff":
                return None
            if inst in (P.WRITE, P.REG_WRITE, P.ACTION, P.FACTORY_RESET, P.REBOOT, P.CLEAR):
                error, _, after = self._execute(inst, prm, my_id)
                if after is not None and not error:
                    after()
            return None
        error, params, after = self._execute(inst, prm, my_id)
        allowed = srl == 2 or (srl == 1 and inst == P.READ)
        reply = self._status(error, params, dxl_id=my_id) if allowed else None
        if after is not None:
            after()
        return reply

    def _execute(self, inst: int, prm: bytes, my_id: int) -> tuple[int, bytes, Any]:
        """(error, params, deferred action run after the reply is built)."""
        if inst == P.READ:
            if len(prm) != 4:
                return P.ERR_DATA_LENGTH, b"", None
            addr, length = prm[0] | prm[1] << 8, prm[2] | prm[3] << 8
            if length == 0 or addr + length > TABLE_SIZE:
                return P.ERR_ACCESS, b"", None
            return 0, self.read_bytes(addr, length), None
        if inst == P.WRITE:
            if len(prm) < 3:
                return P.ERR_DATA_LENGTH, b"", None
            return self.write_bytes(prm[0] | prm[1] << 8, prm[2:]), b"", None
        if inst == P.REG_WRITE:
            if len(prm) < 3:
                return P.ERR_DATA_LENGTH, b"", None
            addr = prm[0] | prm[1] << 8
            err, _ = self._check_write(addr, bytes(prm[2:]))
            if not err:
                self.pending = (addr, bytes(prm[2:]))
            return err, b"", None
        if inst == P.ACTION:
            if self.pending is None:
                return P.ERR_INSTRUCTION, b"", None
            addr, data = self.pending
            self.pending = None
            return self.write_bytes(addr, data), b"", None
        if inst == P.FACTORY_RESET:
            option = prm[0] if len(prm) == 1 else None
            if option not in (0xFF, 0x01, 0x02):
                return P.ERR_DATA_RANGE, b"", None
            keep = {0xFF: (), 0x01: ("id",), 0x02: ("id", "baud_rate")}[option]
            return 0, b"", lambda: self._factory_reset(keep)
        if inst == P.REBOOT:
            return 0, b"", self._reboot
        if inst == P.CLEAR:
            if bytes(prm) != _CLEAR_PARAMS:
                return P.ERR_DATA_RANGE, b"", None
            if self.servo.moving():
                return P.ERR_RESULT_FAIL, b"", None
            self._clear_turns()
            return 0, b"", None
        return P.ERR_INSTRUCTION, b"", None

    def _clear_turns(self) -> None:
        raw = self.servo.present_pulses()
        self.turn_offset = (raw // PULSES_PER_TURN) * PULSES_PER_TURN

    def _factory_reset(self, keep: tuple[str, ...]) -> None:
        self.servo.set_torque(False)
        self._reset(keep=keep)
        self.pending = None
        self._apply_all()

    def _reboot(self) -> None:
        self.servo.reboot()
        self._reset(keep=(), ram_only=True)
        self.pending = None
        self._clear_turns()
        self._apply_all()

    def _group(self, inst: int, prm: bytes, my_id: int, srl: int) -> bytes | None:
        """SYNC/BULK READ/WRITE and their FAST variants (always broadcast)."""
        if inst in (P.FAST_SYNC_READ, P.FAST_BULK_READ):
            plain = self._group(P.SYNC_READ if inst == P.FAST_SYNC_READ else P.BULK_READ, prm, my_id, srl)
            if plain is None:
                return None
            status_pkt = P.decode(plain)
            error, data = status_pkt.params[0], status_pkt.params[1:]
            return P.encode(P.BROADCAST_ID, P.INST_STATUS, bytes([error, my_id]) + data)
        if inst in (P.SYNC_READ, P.SYNC_WRITE):
            if len(prm) < 4:
                return None
            addr, length = prm[0] | prm[1] << 8, prm[2] | prm[3] << 8
            rest = prm[4:]
            if inst == P.SYNC_READ:
                if my_id not in rest or srl < 1:
                    return None
                if length == 0 or addr + length > TABLE_SIZE:
                    return self._status(P.ERR_ACCESS)
                return self._status(0, self.read_bytes(addr, length))
            step = 1 + length
            if length == 0 or len(rest) % step:
                return None
            for k in range(0, len(rest), step):
                if rest[k] == my_id:
                    self.write_bytes(addr, rest[k + 1: k + step])
            return None
        if inst == P.BULK_READ:
            if len(prm) % 5 or srl < 1:
                return None
            for k in range(0, len(prm), 5):
                if prm[k] == my_id:
                    addr, length = prm[k + 1] | prm[k + 2] << 8, prm[k + 3] | prm[k + 4] << 8
                    if length == 0 or addr + length > TABLE_SIZE:
                        return self._status(P.ERR_ACCESS)
                    return self._status(0, self.read_bytes(addr, length))
            return None
        k = 0  # BULK_WRITE: [ID, ADDR_L, ADDR_H, LEN_L, LEN_H, data...] ...
        while k + 5 <= len(prm):
            dxl, addr, length = prm[k], prm[k + 1] | prm[k + 2] << 8, prm[k + 3] | prm[k + 4] << 8
            data = prm[k + 5: k + 5 + length]
            if len(data) != length:
                break
            if dxl == my_id:
                self.write_bytes(addr, data)
            k += 5 + length
        return None

    def identity(self) -> dict[str, Any]:
        """Model, ID, baud rate and dynamics, for logs."""
        return {"model": self.model.name, "model_number": self.model.number, "id": self.dxl_id,
                "baudrate": self.baudrate, "dynamics": self.servo.dynamics,
                "eeprom_bytes": EEPROM_END, "profile_velocity_deg_s": self.servo.v_max
                if math.isfinite(self.servo.v_max) else 0.0}

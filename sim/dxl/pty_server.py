"""Serve a simulated Dynamixel on a pseudo-terminal, in a background thread.

    with start_device("xm430-w350", dxl_id=1, dynamics="ideal") as dev:
        port = PortHandler(dev.port)          # the unmodified dynamixel_sdk
        ...
        dev.device.trip_alert("overload")     # inspect state or inject faults at run time

The pty is made raw (no echo, no line discipline) before anyone opens the slave, and the server
keeps its own slave descriptor open so that a client closing and reopening the port never makes
the master read fail. The server checks the baud rate the client set on the slave (termios) and
ignores traffic at a different rate, as a real servo would ("There is no status packet!").
By default the simulated clock follows the wall clock (`realtime`), and the servo model is kept
current between packets. Port loss (an injected fault or `vanish()`) closes both ends of the pty.

Replies are scheduled, not slept for: each packet is stamped with the time it was read, and its
reply is due at that time + the device's Return Delay Time (+ any injected lateness, `ReplyDelay`),
and never before the reply ahead of it (a servo answers in order). The thread keeps reading while a
reply waits, so a late serving thread or a late reply does not shift the Return Delay Time of the
packets behind it (`ReplySchedule`).
"""

from __future__ import annotations

import contextlib
import heapq
import os
import select
import termios
import threading
import time
import tty
from typing import Any, Literal

from rig.protocols import Clock
from sim.config import FaultConfig, MotorConfig
from sim.dxl.control_table import VELOCITY_UNIT_DEG_S, get_model
from sim.dxl.device import DxlDevice, ReplyDelay
from sim.dxl.packet import PacketReader
from sim.motor import IdealServo, MotorServo

_STALE_S = 0.1  # drop a partial packet older than this (inter-byte timeout)


class ReplySchedule:
    """Replies waiting to be sent, in order: `add(request_t, delay_s, data)`, then `due(now)`."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, bytes]] = []
        self._seq = 0
        self._last_due = float("-inf")

    def add(self, request_t: float, delay_s: float, data: bytes) -> float:
        """Schedule `data` at request_t + delay_s, but not before the reply ahead of it; its due time."""
        due = max(request_t + delay_s, self._last_due)
        self._last_due = due
        heapq.heappush(self._heap, (due, self._seq, data))
        self._seq += 1
        return due

    def next_due(self) -> float | None:
        """When the next reply is due (None when nothing waits)."""
        return self._heap[0][0] if self._heap else None

    def due(self, now: float) -> list[bytes]:
        """Every reply due by `now`, in order, removed from the schedule."""
        out = []
        while self._heap and self._heap[0][0] <= now:
            out.append(heapq.heappop(self._heap)[2])
        return out


def _termios_speed(baudrate: int) -> int | None:
    return getattr(termios, f"B{baudrate}", None)


class DeviceHandle:
    """A running emulated device: `.port` (pty slave path), `.device` (DxlDevice), `.stop()`."""

    def __init__(self, devices: list[DxlDevice], check_baud: bool = True) -> None:
        self.devices = devices
        self.device = devices[0]
        self.check_baud = check_baud
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)  # a full input queue on the client side drops replies
        self.port = os.ttyname(self._slave)
        self._set_speed(self.device.baudrate)
        self._reader = PacketReader()
        self._schedule = ReplySchedule()
        self._wake_r, self._wake_w = os.pipe()
        self._stop = threading.Event()
        self._closed = False
        self._last_rx = 0.0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._serve, name=f"sim-dxl {self.port}", daemon=True)
        self._thread.start()

    def _set_speed(self, baudrate: int) -> None:
        speed = _termios_speed(baudrate)
        if speed is None:
            return
        attrs = termios.tcgetattr(self._slave)
        attrs[4] = attrs[5] = speed
        termios.tcsetattr(self._slave, termios.TCSANOW, attrs)

    def _client_speed_ok(self, dev: DxlDevice) -> bool:
        if not self.check_baud:
            return True
        want = _termios_speed(dev.baudrate)
        if want is None:
            return True
        try:
            attrs = termios.tcgetattr(self._slave)
        except termios.error:
            return True
        return attrs[5] == want

    # --- serving ----------------------------------------------------------------------------
    def _serve(self) -> None:
        try:
            while not self._stop.is_set() and not self._closed:
                self._send_due()
                due = self._schedule.next_due()
                wait = 0.02 if due is None else min(0.02, max(0.0, due - time.monotonic()))
                ready, _, _ = select.select([self._master, self._wake_r], [], [], wait)
                if self._wake_r in ready or self._stop.is_set():
                    break
                if self._master not in ready:
                    for dev in self.devices:
                        with dev.lock:
                            dev.servo.advance()  # keep the model (and alert latches) current
                    if self._reader.buf and time.monotonic() - self._last_rx > _STALE_S:
                        self._reader.clear()
                    continue
                try:
                    data = os.read(self._master, 4096)
                except BlockingIOError:
                    continue
                except OSError:
                    break
                if not data:
                    continue
                self._last_rx = received = time.monotonic()
                self._reader.feed(data)
                for pkt in self._reader.packets():
                    for dev in self.devices:
                        if not self._client_speed_ok(dev):
                            continue
                        reply = dev.handle(pkt)
                        if dev.port_lost:
                            self._close_fds()
                            return
                        if reply is not None:
                            self._schedule.add(received, dev.return_delay_s + dev.last_delay_s, reply)
                self._send_due()
        except Exception as exc:  # surfaced through .error and stop()
            self.error = exc
        finally:
            if self._stop.is_set():
                self._close_fds()

    def _send_due(self) -> None:
        for reply in self._schedule.due(time.monotonic()):
            with contextlib.suppress(BlockingIOError):
                os.write(self._master, reply)

    def _close_fds(self) -> None:
        if self._closed:
            return
        self._closed = True
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    @property
    def alive(self) -> bool:
        """True while the pty exists and the server thread runs."""
        return not self._closed and self._thread.is_alive()

    def vanish(self) -> None:
        """Close the pty now, as if the USB adapter were pulled out."""
        with self.device.lock:
            self.device.port_lost = True
        self._stop.set()
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")
        self._thread.join(timeout=2.0)
        self._close_fds()

    def stop(self) -> None:
        """Stop serving and close the pty; safe to call twice."""
        self._stop.set()
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")
        self._thread.join(timeout=2.0)
        self._close_fds()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._wake_r = self._wake_w = -1

    def __enter__(self) -> DeviceHandle:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.stop()


def make_servo(dynamics: Literal["ideal", "motor"], clock: Clock, faults: FaultConfig,
               motor: MotorConfig | None = None, initial_deg: float = 0.0) -> IdealServo | MotorServo:
    """The servo model behind a device; profile velocity/acceleration start at 0 (unlimited)."""
    if dynamics == "ideal":
        return IdealServo(clock, faults, 0.0, 0.0, initial_deg=initial_deg)
    if dynamics == "motor":
        return MotorServo(motor or MotorConfig(), clock, faults, 0.0, 0.0, initial_deg=initial_deg)
    raise ValueError(f"dynamics must be 'ideal' or 'motor', got {dynamics!r}")


def start_device(model: str = "xm430-w350", dxl_id: int = 1, dynamics: Literal["ideal", "motor"] = "ideal",
                 faults: FaultConfig | None = None, baudrate: int = 57600, clock: Clock | None = None,
                 motor: MotorConfig | None = None, initial_deg: float = 0.0,
                 check_baud: bool = True, late: list[ReplyDelay] | None = None) -> DeviceHandle:
    """Start one emulated X-series servo on a new pty and return its handle (a context manager).

    `clock` defaults to the wall clock (real-time mode: simulated time follows the wall clock).
    `late` makes chosen replies (by number) arrive late (`ReplyDelay`).
    """
    from rig.clock import WallClock

    clock = clock or WallClock()
    faults = faults or FaultConfig()
    servo = make_servo(dynamics, clock, faults, motor, initial_deg)
    device = DxlDevice(get_model(model), servo, clock, dxl_id=dxl_id, baudrate=baudrate, faults=faults,
                       late=late)
    return DeviceHandle([device], check_baud=check_baud)


__all__ = ["DeviceHandle", "ReplyDelay", "ReplySchedule", "start_device", "make_servo", "VELOCITY_UNIT_DEG_S"]

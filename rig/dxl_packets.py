"""Dynamixel Protocol 2.0 packets for the driver: instruction packets out, status packets parsed strictly.

An instruction packet is `FF FF FD 00 | ID | LEN_L LEN_H | INST | params... | CRC_L CRC_H`, a status
packet `FF FF FD 00 | ID | LEN_L LEN_H | 0x55 | ERR | params... | CRC_L CRC_H`; LEN counts
the instruction, the error byte, the (stuffed) params and the two CRC bytes; byte stuffing turns
every `FF FF FD` inside instruction..params into `FF FF FD FD`; CRC-16 with polynomial 0x8005, initial
value 0, no reflection, over header..last param (ROBOTIS e-Manual, "protocol2"; the SDK's
`updateCRC`).

`dynamixel_sdk`'s `rxPacket` checks the header, the ID and the CRC but not that the packet is as
long as the request asked for, so a late reply to an earlier request is taken as the answer to the
next one. `StatusParser` splits received bytes into packets and the driver accepts one only when
its ID, its instruction (0x55) and its parameter count match the request.
"""

from __future__ import annotations

from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
INST_STATUS = 0x55
MAX_PACKET_LENGTH = 1024  # the SDK's RXPACKET_MAX_LEN


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_TABLE = _crc_table()


def crc16(data: bytes | bytearray) -> int:
    """CRC-16/0x8005 (init 0, MSB first, no final xor) of `data`."""
    crc = 0
    for byte in data:
        crc = ((crc << 8) ^ _TABLE[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes | bytearray) -> bytes:
    """Byte stuffing of instruction..params: after every `FF FF FD` insert an extra `FD`."""
    out = bytearray()
    for byte in body:
        out.append(byte)
        if byte == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def instruction(dxl_id: int, inst: int, params: bytes = b"") -> bytes:
    """A complete instruction packet (stuffed, LEN and CRC computed after stuffing)."""
    body = stuff(bytes([inst]) + bytes(params))
    length = len(body) + 2
    head = HEADER + bytes([dxl_id & 0xFF, length & 0xFF, length >> 8]) + body
    crc = crc16(head)
    return head + bytes([crc & 0xFF, crc >> 8])


def unstuff(body: bytes | bytearray) -> bytes:
    """Undo byte stuffing: `FF FF FD FD` -> `FF FF FD`."""
    out = bytearray()
    i, n = 0, len(body)
    while i < n:
        out.append(body[i])
        if body[i] == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF and i + 1 < n \
                and body[i + 1] == 0xFD:
            i += 1
        i += 1
    return bytes(out)


@dataclass(frozen=True)
class StatusPacket:
    """One received packet with a valid CRC: ID, instruction, error byte, unstuffed params."""

    dxl_id: int
    inst: int
    error: int
    params: bytes

    def answers(self, dxl_id: int, n_params: int) -> bool:
        """True when this is a status packet (0x55) from `dxl_id` carrying exactly `n_params` params."""
        return self.inst == INST_STATUS and self.dxl_id == dxl_id and len(self.params) == n_params


class StatusParser:
    """Incremental splitter: `feed(bytes)`, then `packets()` yields StatusPacket, or None for a packet
    whose CRC did not match; bytes before a header are skipped, an incomplete tail stays buffered."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def feed(self, data: bytes) -> None:
        """Append received bytes."""
        self.buf.extend(data)

    def clear(self) -> None:
        """Forget everything buffered."""
        self.buf.clear()

    def packets(self) -> list[StatusPacket | None]:
        """Every complete packet in the buffer, in order (None = corrupt)."""
        out: list[StatusPacket | None] = []
        buf = self.buf
        while True:
            start = buf.find(HEADER)
            if start < 0:
                del buf[: max(0, len(buf) - 3)]
                return out
            del buf[:start]
            if len(buf) < 7:
                return out
            length = buf[5] | (buf[6] << 8)
            if length < 4 or length + 7 > MAX_PACKET_LENGTH:
                del buf[:1]  # not a status packet header: resynchronise
                continue
            total = 7 + length
            if len(buf) < total:
                return out
            raw = bytes(buf[:total])
            del buf[:total]
            if crc16(raw[:-2]) != (raw[-2] | (raw[-1] << 8)):
                out.append(None)
                continue
            body = unstuff(raw[7:-2])
            out.append(StatusPacket(raw[4], body[0], body[1] if len(body) > 1 else 0, body[2:]))

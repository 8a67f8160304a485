"""rig.dxl_packets: the driver's own packet layer, checked against the emulator's (sim.dxl.packet)."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from rig.dxl_packets import INST_STATUS, StatusParser, crc16, instruction
from sim.dxl import packet as P


def test_crc_matches_the_e_manual_ping_example():
    assert instruction(1, 0x01)[-2:] == bytes([0x19, 0x4E])
    assert crc16(b"\xff\xff\xfd\x00\x01\x03\x00\x01") == 0x4E19


@given(st.integers(0, 253), st.integers(0, 255), st.binary(max_size=40))
def test_instruction_packets_equal_the_emulators(dxl_id, inst, params):
    assert instruction(dxl_id, inst, params) == P.encode(dxl_id, inst, params)


@given(st.lists(st.tuples(st.integers(0, 252), st.integers(0, 255), st.binary(max_size=12)), max_size=5),
       st.binary(max_size=8))
def test_parser_splits_stuffed_status_packets_after_junk(replies, junk):
    parser = StatusParser()
    raw = junk.replace(b"\xff\xff\xfd", b"") + b"".join(P.status(i, e, p) for i, e, p in replies)
    for k in range(0, len(raw), 7):  # in arbitrary chunks
        parser.feed(raw[k:k + 7])
    got = []
    for _ in range(2):
        got += parser.packets()
    assert [(g.dxl_id, g.error, g.params) for g in got] == replies
    assert all(g.inst == INST_STATUS for g in got)


def test_answers_checks_id_instruction_and_param_count():
    parser = StatusParser()
    parser.feed(P.status(1, 0, b"\x01\x02\x03\x04") + P.status(2, 0, b"\x05") + P.encode(1, 0x02, b"\x07")
                + P.status(1, 0, b"\xa1"))
    a, b, c, d = parser.packets()
    assert a.answers(1, 4) and not a.answers(1, 1)  # a 4-byte READ's reply is not a 1-byte READ's
    assert not b.answers(1, 1)  # another ID
    assert not c.answers(1, 1)  # not a status packet
    assert d.answers(1, 1) and d.params == b"\xa1"


def test_corrupt_packet_is_reported_as_none():
    parser = StatusParser()
    bad = bytearray(P.status(1, 0, b"\x10"))
    bad[-1] ^= 0xFF
    parser.feed(bytes(bad) + P.status(1, 0, b"\x11"))
    first, second = parser.packets()
    assert first is None and second.params == b"\x11"

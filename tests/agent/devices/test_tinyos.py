"""TinyOS serial framing: docs/hardware.md vectors, deframer drop rules, property tests."""
from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.devices import tinyos

VECTOR_BODY = bytes.fromhex("4500ffff00010222060102")
VECTOR_FRAME = bytes.fromhex("7e4500ffff000102220601027faf7e")


def test_crc16_is_xmodem():
    assert tinyos.crc16(b"123456789") == 0x31C3


def test_hardware_md_frame_vector():
    assert tinyos.encode_frame(VECTOR_BODY) == VECTOR_FRAME


def test_hardware_md_ack_vector():
    assert tinyos.encode_ack(0x0E) == bytes.fromhex("7e430e51b97e")


def test_build_packet_gives_the_vector_body():
    assert tinyos.build_packet(b"\x01\x02", am_type=0x06, src=0x0001) == VECTOR_BODY


def test_parse_packet_reads_the_am_header():
    packet = tinyos.parse_packet(VECTOR_BODY)
    assert packet == tinyos.Packet(0x45, None, tinyos.AmHeader(0xFFFF, 1, 2, 0x22, 6),
                                   b"\x01\x02")


def test_packet_with_ack_carries_its_token():
    body = tinyos.build_packet(b"\xaa", am_type=9, token=0x33)
    assert body[:2] == b"\x44\x33"
    packet = tinyos.parse_packet(body)
    assert (packet.protocol, packet.token, packet.payload) == (0x44, 0x33, b"\xaa")


def test_protocol_bytes_are_configurable():
    old = tinyos.ProtocolBytes(packet_no_ack=0x42, packet_ack=0x41, ack=0x40)
    body = tinyos.build_packet(b"\x01", am_type=1, protocol=old)
    assert body[0] == 0x42
    assert tinyos.parse_packet(body, old).payload == b"\x01"
    assert tinyos.encode_ack(5, old)[1] == 0x40
    with pytest.raises(tinyos.PacketError) as err:
        tinyos.parse_packet(body)
    assert err.value.reason == "protocol"


@pytest.mark.parametrize("body, reason", [
    (b"", "short"),
    (b"\x43\x0e", "protocol"),                      # an ack is not a packet
    (b"\x45\x00\xff\xff\x00", "short"),             # truncated AM header
    (b"\x45\x01\xff\xff\x00\x01\x00\x22\x06", "dispatch"),
    (b"\x45\x00\xff\xff\x00\x01\x05\x22\x06\x01", "length"),
])
def test_parse_packet_rejects_malformed_bodies(body, reason):
    with pytest.raises(tinyos.PacketError) as err:
        tinyos.parse_packet(body)
    assert err.value.reason == reason


def test_escaping_of_flag_and_escape_bytes():
    body = b"\x45\x7e\x7d\x00"
    frame = tinyos.encode_frame(body)
    assert frame[1:-1].count(b"\x7e") == 0
    assert b"\x7d\x5e\x7d\x5d" in frame
    assert tinyos.Deframer().feed(frame) == [body]


def test_deframer_takes_a_frame_byte_by_byte():
    deframer = tinyos.Deframer()
    out = [body for byte in VECTOR_FRAME for body in deframer.feed(bytes((byte,)))]
    assert out == [VECTOR_BODY]
    assert deframer.drops == {}


def test_bytes_before_the_first_flag_are_a_partial_frame():
    deframer = tinyos.Deframer()
    assert deframer.feed(b"\x01\x02\x03" + VECTOR_FRAME) == [VECTOR_BODY]
    assert deframer.drops == {}


def test_bad_crc_drops_the_frame_but_keeps_sync():
    bad = bytearray(VECTOR_FRAME)
    bad[5] ^= 0x01
    deframer = tinyos.Deframer()
    # Frames sharing a flag: the one after the bad frame must still come through.
    assert deframer.feed(bytes(bad) + VECTOR_FRAME[1:]) == [VECTOR_BODY]
    assert deframer.drops == {"crc": 1}


def test_short_frames_are_ignored_and_counted():
    deframer = tinyos.Deframer()
    assert deframer.feed(b"\x7e\x7e\x7e\x45\x00\x7e" + VECTOR_FRAME) == [VECTOR_BODY]
    assert deframer.drops == {"short": 1}   # back-to-back flags are not a drop


def test_escape_followed_by_flag_resyncs_at_the_next_flag():
    deframer = tinyos.Deframer()
    # As in serialsource.c: after the error, bytes up to the next flag are discarded, so a
    # frame that shares the error's flag is lost and the one after it is kept.
    stream = b"\x7e\x45\x01\x7d" + VECTOR_FRAME + VECTOR_FRAME
    assert deframer.feed(stream) == [VECTOR_BODY]
    assert deframer.drops == {"escape": 1}


def test_crc_bytes_are_escaped_too():
    body = bytes.fromhex("45003435")       # its CRC is 0x7d7e: both bytes need escaping
    assert tinyos.crc16(body) == 0x7D7E
    frame = tinyos.encode_frame(body)
    assert frame == b"\x7e" + body + b"\x7d\x5e\x7d\x5d\x7e"
    assert tinyos.Deframer().feed(frame) == [body]


def test_overlong_run_without_a_flag_is_dropped():
    deframer = tinyos.Deframer(mtu_bytes=16)
    assert deframer.feed(b"\x7e" + b"\x11" * 100) == []
    assert deframer.feed(b"\x22" * 10 + VECTOR_FRAME) == [VECTOR_BODY]
    assert deframer.drops == {"overlong": 1}


def test_drops_can_be_counted_into_a_shared_dict():
    counts: dict[str, int] = {"lost": 3}
    deframer = tinyos.Deframer(drops=counts)
    deframer.feed(b"\x7e\x45\x00\x00\x00\x7e")
    assert counts == {"lost": 3, "crc": 1}


def test_ack_token_must_be_a_byte():
    with pytest.raises(ValueError, match="0..255"):
        tinyos.encode_ack(256)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.lists(st.binary(min_size=2, max_size=80), max_size=10))
def test_round_trip_of_arbitrary_bodies(bodies):
    stream = b"".join(tinyos.encode_frame(b) for b in bodies)
    deframer = tinyos.Deframer()
    assert deframer.feed(stream) == bodies
    assert deframer.drops == {}


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(st.lists(st.tuples(st.binary(max_size=40).map(lambda g: g.replace(b"\x7e", b"")),
                          st.binary(min_size=2, max_size=60)), max_size=8))
def test_frames_survive_garbage_between_them(items):
    # Garbage without a flag becomes its own bad segment; the next frame is intact unless
    # the garbage ends in an unescaped escape (a resync, which loses that frame by design).
    # Before the very first flag the deframer is not yet in sync: it skips what comes, so an
    # escape there resyncs nothing (found by hypothesis: garbage b"}" ahead of one frame).
    stream, expected = b"", []
    for garbage, body in items:
        in_sync = bool(stream)
        stream += garbage + tinyos.encode_frame(body)
        trailing = len(garbage) - len(garbage.rstrip(b"\x7d"))
        if trailing % 2 == 0 or not in_sync:
            expected.append(body)
    assert tinyos.Deframer().feed(stream) == expected


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.binary(max_size=400), st.lists(st.integers(0, 400), max_size=6))
def test_chunking_never_changes_the_result(stream, cuts):
    whole = tinyos.Deframer()
    expected = whole.feed(stream)
    pieces = tinyos.Deframer()
    got, start = [], 0
    for cut in sorted(cuts) + [len(stream)]:
        got += pieces.feed(stream[start:cut])
        start = max(start, cut)
    assert got == expected
    assert pieces.drops == whole.drops
    # Whatever came out passed the CRC, for arbitrary input.
    for body in got:
        assert tinyos.Deframer().feed(tinyos.encode_frame(body)) == [body]

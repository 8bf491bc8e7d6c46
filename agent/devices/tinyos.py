"""TinyOS 2.x serial framing (HDLC-like) and the active-message (AM) packet inside it.

Frame on the wire: 0x7E, escaped(body + CRC), 0x7E. Inside, 0x7E and 0x7D travel as
0x7D, byte ^ 0x20. The CRC is CRC-16/XMODEM (poly 0x1021, init 0, not reflected) over the
body, sent low byte first. The body starts with a protocol byte (0x45 packet without ack,
0x44 packet with ack + one token byte, 0x43 ack + token), then for packets a dispatch byte
(0 = active message), the AM header (dest, src: big-endian uint16; length, group, type: one
byte each) and the payload. See docs/wimu-packet.md and docs/hardware.md.

Framing (`encode_frame`, `Deframer`) knows nothing of packets; `build_packet`/`parse_packet`
know nothing of flags and escapes.
"""
from __future__ import annotations

import binascii
import re
import struct
from dataclasses import dataclass
from typing import NamedTuple

FLAG = 0x7E
ESCAPE = 0x7D
_FLAG_B = b"\x7e"
_ESCAPE_B = b"\x7d"
# The reference hosts (serialsource.c, Java Packetizer) use a 256-byte MTU; longer runs
# without a flag are line noise, and keeping them would let garbage grow the buffer forever.
DEFAULT_MTU_BYTES = 256
_CRC_BYTES = 2
# A frame needs at least a protocol byte, a token/dispatch byte and the CRC; the reference
# hosts silently ignore anything shorter than 4 unescaped bytes.
MIN_FRAME_BYTES = 4

DISPATCH_AM = 0x00
AM_BROADCAST = 0xFFFF
_AM_HEADER = struct.Struct(">BHHBBB")  # dispatch, dest, src, length, group, type


def crc16(data: bytes) -> int:
    """CRC-16/XMODEM of `data` (check("123456789") = 0x31C3).

    binascii.crc_hqx is exactly this CRC (CCITT polynomial, caller-given init, no reflection)
    and is C code in the standard library: faster than a table loop and no dependency.
    """
    return binascii.crc_hqx(data, 0)


def _escape(data: bytes) -> bytes:
    # 0x7D first, or the 0x7D bytes introduced by escaping 0x7E would be escaped again.
    return data.replace(b"\x7d", b"\x7d\x5d").replace(b"\x7e", b"\x7d\x5e")


_ESCAPED_PAIR = re.compile(rb"\x7d(.)", re.DOTALL)
# Any byte may follow the escape (the reference hosts XOR whatever comes), not only 5D/5E.
_UNESCAPED = {bytes([b]): bytes([b ^ 0x20]) for b in range(256)}


def _unescape(data: bytes) -> bytes:
    return _ESCAPED_PAIR.sub(lambda m: _UNESCAPED[m.group(1)], data)


def encode_frame(body: bytes) -> bytes:
    """The complete frame for `body`: flags, escaped body and CRC (low byte first)."""
    crc = crc16(body)
    return _FLAG_B + _escape(body + bytes((crc & 0xFF, crc >> 8))) + _FLAG_B


@dataclass(frozen=True)
class ProtocolBytes:
    """The protocol byte values; some TinyOS versions number them differently."""

    packet_no_ack: int = 0x45
    packet_ack: int = 0x44
    ack: int = 0x43


TINYOS_2 = ProtocolBytes()


def encode_ack(token: int, protocol: ProtocolBytes = TINYOS_2) -> bytes:
    """The ack frame a host returns for a packet-with-ack carrying `token`."""
    if not 0 <= token <= 0xFF:
        raise ValueError(f"ack token {token!r}: expected one byte, 0..255")
    return encode_frame(bytes((protocol.ack, token)))


class Deframer:
    """Incremental deframer: `feed(bytes)` returns the CRC-checked bodies completed so far.

    Returned bodies exclude the CRC. Drops are counted in `drops` by reason:
    - "short": a non-empty frame under 4 unescaped bytes (two flags back to back are normal
      and not counted),
    - "crc": the CRC did not match; sync is kept, the next flag starts the next frame,
    - "escape": an escape byte followed by a flag; as in the reference hosts this loses sync
      and every byte up to the next flag is discarded,
    - "overlong": more than `mtu_bytes` without a flag; discarded up to the next flag.
    Bytes before the first flag ever seen are a partial frame and are discarded silently.
    Pass a dict as `drops` to have the counts added to it (e.g. PacketCounts.rejected).
    """

    def __init__(self, mtu_bytes: int = DEFAULT_MTU_BYTES, drops: dict[str, int] | None = None):
        if mtu_bytes < MIN_FRAME_BYTES:
            raise ValueError(f"mtu_bytes {mtu_bytes!r}: expected at least {MIN_FRAME_BYTES}")
        # Escaping can double every byte; the MTU counts unescaped bytes.
        self._max_escaped_bytes = 2 * (mtu_bytes + _CRC_BYTES)
        self.drops: dict[str, int] = {} if drops is None else drops
        self._pending = b""
        self._in_sync = False

    def _drop(self, reason: str) -> None:
        self.drops[reason] = self.drops.get(reason, 0) + 1

    def feed(self, data: bytes) -> list[bytes]:
        buffer = self._pending + data if self._pending else bytes(data)
        last_flag = buffer.rfind(_FLAG_B)
        if last_flag < 0:
            self._keep_pending(buffer)
            return []
        self._pending = b""
        segments = buffer[:last_flag].split(_FLAG_B)
        bodies: list[bytes] = []
        for segment in segments:
            if not self._in_sync:
                # The flag ending this segment is where sync starts again.
                self._in_sync = True
                continue
            if not segment:
                continue
            body = self._check(segment)
            if body is not None:
                bodies.append(body)
        self._keep_pending(buffer[last_flag + 1:])
        return bodies

    def _keep_pending(self, tail: bytes) -> None:
        if not self._in_sync:
            self._pending = b""
        elif len(tail) > self._max_escaped_bytes:
            self._drop("overlong")
            self._in_sync = False
            self._pending = b""
        else:
            self._pending = tail

    def _check(self, segment: bytes) -> bytes | None:
        if segment.endswith(_ESCAPE_B):
            # An odd run of trailing escapes means the last one escapes the flag itself.
            trailing = len(segment) - len(segment.rstrip(_ESCAPE_B))
            if trailing % 2:
                self._drop("escape")
                self._in_sync = False
                return None
        frame = _unescape(segment) if _ESCAPE_B in segment else segment
        if len(frame) < MIN_FRAME_BYTES:
            self._drop("short")
            return None
        body = frame[:-_CRC_BYTES]
        if crc16(body) != frame[-2] | (frame[-1] << 8):
            self._drop("crc")
            return None
        return body


class AmHeader(NamedTuple):
    dest: int
    src: int
    length: int
    group: int
    am_type: int


class Packet(NamedTuple):
    """A parsed frame body. `token` is the ack token of a packet-with-ack, else None."""

    protocol: int
    token: int | None
    header: AmHeader
    payload: bytes


class PacketError(ValueError):
    """A body that is not a well-formed AM packet; `reason` names the check that failed."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


def build_packet(payload: bytes, am_type: int, *, src: int = 0, dest: int = AM_BROADCAST,
                 group: int = 0x22, token: int | None = None,
                 protocol: ProtocolBytes = TINYOS_2) -> bytes:
    """The frame body of an AM packet: protocol byte, [token], dispatch, AM header, payload.

    Without `token` it is a packet without ack; with one, a packet-with-ack.
    Group 0x22 is TinyOS's default TOS_AM_GROUP.
    """
    if len(payload) > 0xFF:
        raise ValueError(f"AM payload of {len(payload)} bytes: expected at most 255")
    head = (bytes((protocol.packet_no_ack,)) if token is None
            else bytes((protocol.packet_ack, token)))
    return head + _AM_HEADER.pack(DISPATCH_AM, dest, src, len(payload), group, am_type) + payload


def parse_packet(body: bytes, protocol: ProtocolBytes = TINYOS_2) -> Packet:
    """Split a frame body into protocol, token, AM header and payload.

    Raises PacketError with reason "protocol" (not a packet protocol byte), "dispatch"
    (not an active message), "short" (truncated header) or "length" (the header's length
    byte disagrees with the payload).
    """
    if not body:
        raise PacketError("short", "empty frame body: expected a protocol byte")
    kind = body[0]
    if kind == protocol.packet_no_ack:
        token, start = None, 1
    elif kind == protocol.packet_ack and len(body) > 1:
        token, start = body[1], 2
    else:
        raise PacketError(
            "protocol", f"protocol byte 0x{kind:02x}: expected a packet, 0x"
            f"{protocol.packet_no_ack:02x} or 0x{protocol.packet_ack:02x}")
    end = start + _AM_HEADER.size
    if len(body) < end:
        raise PacketError("short", f"frame body of {len(body)} bytes: expected at least "
                                   f"{end} for the AM header")
    dispatch, dest, src, length, group, am_type = _AM_HEADER.unpack_from(body, start)
    if dispatch != DISPATCH_AM:
        raise PacketError("dispatch", f"dispatch byte 0x{dispatch:02x}: expected 0x00 (AM)")
    payload = body[end:]
    if len(payload) != length:
        raise PacketError("length", f"AM header says {length} payload bytes, frame holds "
                                    f"{len(payload)}")
    return Packet(kind, token, AmHeader(dest, src, length, group, am_type), payload)

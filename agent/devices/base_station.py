"""The WIMU base station's serial stream: TinyOS frames → AM packets → range-checked samples.

Implements interfaces.BaseStationReader. The port is opened with serial.serial_for_url, so a
device path, a pty, `loop://` or `spy://...` all work. Packets-with-ack are acknowledged, as
a TinyOS host must, or the mote would resend them.
"""
from __future__ import annotations

import time

import numpy as np
import serial

from agent.devices import tinyos, wimu_packet
from agent.devices.interfaces import DeviceError, DeviceUnplugged, PacketCounts, WimuSample

# The Tyndall base station's virtual COM port; the rate means nothing on a pty or USB CDC.
DEFAULT_BAUDRATE = 115200
# How long one blocking read waits for the first byte; short, so read_samples keeps to its
# own time-out.
_POLL_S = 0.01
_READ_CHUNK_BYTES = 65536
_SEQUENCE_MODULO = 65536


class TinyOsBaseStation:
    """Read WIMU samples from a base station at `url`.

    Options: baudrate, am_type (the payload's AM type, default wimu_packet.WIMU_AM_TYPE),
    protocol (tinyos.ProtocolBytes), mtu_bytes.

    counts.rejected reasons: the deframer's ("crc", "short", "escape", "overlong"), the
    packet's ("protocol", "dispatch", "length", "am_type"), the range check's
    ("range:<channel>") and "lost": sequence numbers never received intact, per unit (this
    includes packets whose frames were rejected for crc/escape/short, since their sequence
    number cannot be read). Range-rejected packets are not lost: their sequence is readable.
    A backward or half-counter jump is not counted as lost.
    """

    def __init__(self, url: str, *, baudrate: int = DEFAULT_BAUDRATE,
                 am_type: int = wimu_packet.WIMU_AM_TYPE,
                 protocol: tinyos.ProtocolBytes = tinyos.TINYOS_2,
                 mtu_bytes: int = tinyos.DEFAULT_MTU_BYTES):
        self.url = url
        self.am_type = am_type
        self.protocol = protocol
        self.counts = PacketCounts()
        self._mtu_bytes = mtu_bytes
        self._deframer = tinyos.Deframer(mtu_bytes=mtu_bytes, drops=self.counts.rejected)
        self._last_sequence: dict[int, int] = {}
        try:
            self._port = serial.serial_for_url(url, baudrate=baudrate, timeout=_POLL_S)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceError(f"cannot open base station port {url!r}: {exc} "
                              "(expected a serial device path or a pyserial URL)") from exc

    def read_samples(self, timeout_s: float) -> list[WimuSample]:
        """Samples decoded from what arrives within timeout_s.

        Returns as soon as a read yields at least one accepted sample (after taking every
        byte already buffered), or an empty list once timeout_s has passed.
        """
        deadline_s = time.monotonic() + max(0.0, timeout_s)
        while True:
            samples = self.decode(self._read_available())
            if samples or time.monotonic() >= deadline_s:
                return samples

    def discard_input(self) -> None:
        """Flush the port's input and start over: resync on the next flag, and forget the
        last sequence numbers, so the gap to the live stream is not counted as lost."""
        try:
            self._port.reset_input_buffer()
        except (serial.SerialException, OSError) as exc:
            raise DeviceUnplugged(f"base station port {self.url!r} went away: {exc}") from exc
        self._deframer = tinyos.Deframer(mtu_bytes=self._mtu_bytes, drops=self.counts.rejected)
        self._last_sequence.clear()

    def _read_available(self) -> bytes:
        try:
            data: bytes = self._port.read(1)  # waits up to _POLL_S for the first byte
            if data:
                waiting = self._port.in_waiting
                if waiting:
                    data += self._port.read(min(waiting, _READ_CHUNK_BYTES))
            return data
        except (serial.SerialException, OSError) as exc:
            # pyserial reports a closed pty master as "readiness to read but returned no
            # data" or EIO; a pulled USB adapter looks the same.
            raise DeviceUnplugged(f"base station port {self.url!r} went away: {exc}") from exc

    def decode(self, data: bytes) -> list[WimuSample]:
        """Feed raw bytes through deframer, packet parser and range check (no I/O)."""
        payloads = []
        for body in self._deframer.feed(data):
            payload = self._payload(body)
            if payload is not None:
                payloads.append(payload)
        if not payloads:
            return []
        unit_ids, sequences, codes = wimu_packet.decode_payloads(b"".join(payloads))
        self._count_lost(unit_ids, sequences)
        rejected = wimu_packet.range_reject_reasons(codes)
        keep = np.ones(len(payloads), dtype=bool)
        for row, reason in rejected:
            self.counts.reject(reason)
            keep[row] = False
        self.counts.accepted += int(keep.sum())
        return [WimuSample(int(u), int(s), c)
                for u, s, c in zip(unit_ids[keep], sequences[keep], codes[keep], strict=True)]

    def _payload(self, body: bytes) -> bytes | None:
        try:
            packet = tinyos.parse_packet(body, self.protocol)
        except tinyos.PacketError as exc:
            self.counts.reject(exc.reason)
            return None
        if packet.token is not None:
            self._write(tinyos.encode_ack(packet.token, self.protocol))
        if packet.header.am_type != self.am_type:
            self.counts.reject("am_type")
            return None
        if len(packet.payload) != wimu_packet.PAYLOAD_BYTES:
            self.counts.reject("length")
            return None
        return packet.payload

    def _count_lost(self, unit_ids: np.ndarray, sequences: np.ndarray) -> None:
        lost = 0
        for unit_id in np.unique(unit_ids):
            seq = sequences[unit_ids == unit_id]
            previous = self._last_sequence.get(int(unit_id))
            if previous is not None:
                seq = np.concatenate(([previous], seq))
            gaps = (np.diff(seq) - 1) % _SEQUENCE_MODULO
            # A jump of half the counter or more is a duplicate, a reorder or a unit restart.
            lost += int(gaps[gaps < _SEQUENCE_MODULO // 2].sum())
            self._last_sequence[int(unit_id)] = int(seq[-1])
        if lost:
            self.counts.rejected["lost"] = self.counts.rejected.get("lost", 0) + lost

    def _write(self, data: bytes) -> None:
        try:
            self._port.write(data)
        except (serial.SerialException, OSError) as exc:
            raise DeviceUnplugged(f"base station port {self.url!r} went away: {exc}") from exc

    def close(self) -> None:
        try:
            self._port.close()
        except Exception:  # noqa: BLE001 - close() must never raise (interface contract)
            pass

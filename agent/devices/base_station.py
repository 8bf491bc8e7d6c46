"""The WIMU base station's serial stream: TinyOS frames → AM packets → range-checked samples.

Implements interfaces.BaseStationReader. The port is opened with serial.serial_for_url, so a
device path, a pty, `loop://` or `spy://...` all work. Packets-with-ack are acknowledged, as
a TinyOS host must, or the mote would resend them.

A port given by a link name (/dev/serial/by-id/..., a udev SYMLINK: agent.devices.port_names)
that fails (EIO: the USB cable pulled, the adapter reset) is closed and reopened by that name
for `replug_grace_s`: udev moves the link onto the re-enumerated adapter, and the stream goes
on; the packets sent meanwhile are counted as lost. Only when the name stays unopenable for the
whole grace does a read raise DeviceUnplugged, saying why. A device node (/dev/ttyUSB0, a pty)
is never reopened: after a replug its name may be another device's (the turntable's adapter,
someone else's pty), so its failure raises DeviceUnplugged at once, with the advice to use the
by-id name.
"""
from __future__ import annotations

import logging
import os
import time

import numpy as np
import serial

from agent.devices import tinyos, wimu_packet
from agent.devices.interfaces import DeviceError, DeviceUnplugged, PacketCounts, WimuSample
from agent.devices.port_names import replug_advice

log = logging.getLogger(__name__)

# The Tyndall base station's virtual COM port; the rate means nothing on a pty or USB CDC.
DEFAULT_BAUDRATE = 115200
# How long one blocking read waits for the first byte; short, so read_samples keeps to its
# own time-out.
_POLL_S = 0.01
_READ_CHUNK_BYTES = 65536
_SEQUENCE_MODULO = 65536
# A USB adapter plugged back in is re-enumerated and its by-id link recreated by udev within
# about a second. The grace is shorter than the capture's sample_timeout_s (2 s), so a run
# that cannot go on ends for the unplug, not for the silence it causes.
DEFAULT_REPLUG_GRACE_S = 1.5
# How often a vanished port is tried again during the grace.
_REOPEN_INTERVAL_S = 0.1


class TinyOsBaseStation:
    """Read WIMU samples from a base station at `url`.

    Options: baudrate, am_type (the payload's AM type, default wimu_packet.WIMU_AM_TYPE),
    protocol (tinyos.ProtocolBytes), mtu_bytes, replug_grace_s (how long a link name is
    reopened).
    `reopens` counts the times the port came back after a failure.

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
                 mtu_bytes: int = tinyos.DEFAULT_MTU_BYTES,
                 replug_grace_s: float = DEFAULT_REPLUG_GRACE_S):
        self.url = url
        self.am_type = am_type
        self.protocol = protocol
        self.counts = PacketCounts()
        self.replug_grace_s = replug_grace_s
        self.reopens = 0
        # Only a link names one device across replugs (see the module docstring).
        self._reopens_by_name = os.path.islink(url)
        self._baudrate = baudrate
        self._mtu_bytes = mtu_bytes
        self._deframer = tinyos.Deframer(mtu_bytes=mtu_bytes, drops=self.counts.rejected)
        self._last_sequence: dict[int, int] = {}
        # While the port is gone: when it failed, why, and when it was last tried.
        self._gone_since_s: float | None = None
        self._gone_reason = ""
        self._next_reopen_s = 0.0
        try:
            self._port: serial.SerialBase | None = self._open()
        except (serial.SerialException, OSError, ValueError) as exc:
            advice = replug_advice(url)
            raise DeviceError(f"cannot open base station port {url!r}: {exc} "
                              "(expected a serial device path or a pyserial URL)"
                              + (f"; {advice}" if advice else "")) from exc

    def _open(self) -> serial.SerialBase:
        return serial.serial_for_url(self.url, baudrate=self._baudrate, timeout=_POLL_S)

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
        if self._port is not None:
            try:
                self._port.reset_input_buffer()
            except (serial.SerialException, OSError) as exc:
                self._lose_port(exc)
        self._deframer = tinyos.Deframer(mtu_bytes=self._mtu_bytes, drops=self.counts.rejected)
        self._last_sequence.clear()

    def _read_available(self) -> bytes:
        port = self._port or self._reopen()
        if port is None:
            time.sleep(_POLL_S)  # as long as a read of a quiet line would wait
            return b""
        try:
            data: bytes = port.read(1)  # waits up to _POLL_S for the first byte
            if data:
                waiting = port.in_waiting
                if waiting:
                    data += port.read(min(waiting, _READ_CHUNK_BYTES))
            return data
        except (serial.SerialException, OSError) as exc:
            # pyserial reports a closed pty master as "readiness to read but returned no
            # data" or EIO; a pulled USB adapter looks the same.
            self._lose_port(exc)
            return b""

    def _lose_port(self, exc: Exception) -> None:
        """The port failed: close it and start the replug grace (DeviceUnplugged at once for
        a device node)."""
        self._close_port()
        self._gone_since_s = time.monotonic()
        self._gone_reason = str(exc)
        self._next_reopen_s = 0.0
        if not self._reopens_by_name:
            raise self._gone_for_good() from exc
        log.warning("base station port %r failed (%s); reopening it for up to %g s",
                    self.url, exc, self.replug_grace_s)

    def _gone_for_good(self) -> DeviceUnplugged:
        advice = replug_advice(self.url)
        return DeviceUnplugged(f"base station port {self.url!r} went away: {self._gone_reason}"
                               + (f"; {advice}" if advice else ""))

    def _reopen(self) -> serial.SerialBase | None:
        """The port opened again by its name, None while the grace lasts; DeviceUnplugged
        once it is over."""
        now_s = time.monotonic()
        if self._gone_since_s is None:
            raise DeviceError(f"base station port {self.url!r} was closed by its owner")
        if not self._reopens_by_name:
            raise self._gone_for_good()
        if now_s < self._next_reopen_s:
            return None
        self._next_reopen_s = now_s + _REOPEN_INTERVAL_S
        try:
            self._port = self._open()
        except (serial.SerialException, OSError, ValueError) as exc:
            if now_s - self._gone_since_s >= self.replug_grace_s:
                raise DeviceUnplugged(
                    f"base station port {self.url!r} went away ({self._gone_reason}) and "
                    f"could not be opened again within {self.replug_grace_s:g} s "
                    f"({exc})") from exc
            return None
        # A frame cut by the unplug must not be glued to the new stream's first bytes; the
        # sequence numbers are kept, so what the unit sent meanwhile is counted as lost.
        self._deframer = tinyos.Deframer(mtu_bytes=self._mtu_bytes, drops=self.counts.rejected)
        self.reopens += 1
        log.warning("base station port %r reopened after %.2f s", self.url,
                    now_s - self._gone_since_s)
        self._gone_since_s = None
        return self._port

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
        if self._port is None:
            return  # an ack for a port that is gone: the next read reopens or gives up
        try:
            self._port.write(data)
        except (serial.SerialException, OSError) as exc:
            self._lose_port(exc)

    def _close_port(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception:  # noqa: BLE001 - closing a failed port must not raise
                pass

    def close(self) -> None:
        self._close_port()

    def __enter__(self) -> TinyOsBaseStation:
        return self  # the port opens at the first read

    def __exit__(self, *exc_info: object) -> None:
        self.close()

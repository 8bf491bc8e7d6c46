"""Time for the step capture: the WIMU's clock, the controller's clock mapped onto it, and
the record of samples that step windows are cut from.

The lab has two unsynchronised serial streams: WIMU samples, each stamped by the WIMU's
packet counter, and controller status lines, each stamped by the controller's program clock
(docs/turntable-status.md). Neither knows the other's clock, and both reach the host late by
however long the line, the USB stack and a busy host took. A step's window is therefore
decided in WIMU time from the controller's *reported* times, never from when a line happened
to arrive:

- `DeviceClock` turns sequence numbers into WIMU seconds and estimates WIMU "now" at a wall
  time from the best of the last 10 s of bursts (each burst is a lower bound: it was taken
  before it came), so a stretch of late bursts does not drag it.
- `ProgramClock` maps the controller's program time onto WIMU time by one offset. Each line
  gives `WIMU now at arrival - its program time`, which is the true offset plus that line's
  delay; a low quantile over recent lines, dated by the device clock as it stands when
  asked, is the prompt ones' value. A late STEPEND then no longer lets the next ramp into a
  step: its own time says when the step ended.
- `SampleRecord` keeps the run's samples (and the reported rates) until a window is cut from
  them, by WIMU time alone, so membership does not depend on which stream came first.
"""
from __future__ import annotations

import collections

import numpy as np

from app.contracts.channels import CHANNELS

_SEQUENCE_MODULO = 65536
# Bursts the device clock remembers: the wall time they span, and a cap on their number.
# The clock's rate comes from the least delayed bursts of the span's two halves, so a longer
# span measures it better (a burst's delay over the span's length); "now" is the best of the
# span's bursts advanced at that rate, so it survives a stretch in which every burst came late.
_HISTORY_WALL_S = 10.0
_HISTORY_BURSTS = 2048
# Shorter wall spans (or fewer bursts) measure burst jitter, or the backlog that came right
# after the port was flushed, rather than the clock's rate: no "now" is dated from them.
_MIN_RATE_SPAN_WALL_S = 0.2
_MIN_RATE_BURSTS = 8
# Passes of the rate estimate's search for the least delayed bursts; the second rarely moves.
_RATE_REFINEMENTS = 2
# Status lines whose offsets the program clock takes a low quantile of (10 s of a 0.1 s
# status period): enough that many came promptly, recent enough to follow a slow drift.
_RECENT_STATUS_LINES = 100
# A counter jump is believed up to this multiple of the time elapsed (at the clock's rate)
# plus this much WIMU time: bursts come late and in lumps, never from the future.
_GAP_RATE_MARGIN = 1.5
_GAP_SLACK_S = 1.0
_OFFSET_QUANTILE = 0.1


class DeviceClock:
    """WIMU time from its 16-bit packet counter (unwrapped), and an estimate of WIMU "now".

    Only a packet that moves the counter forward, by no more than the time since the last one
    allows, moves the clock. Any other is dropped and counted in `dropped` by reason:
    "duplicate" (the same counter again), "reordered" (up to a second behind the newest, so
    it came late), "replayed" (further behind, or further ahead than the WIMU can have
    counted since the last packet: an old packet sent again after the counter wrapped). So
    one bad packet can never move the clock for the rest of the run. A jump further ahead
    is believed once the next packet follows on from it: a replay is one old packet, but a
    host starved for longer than the allowance then reads the stream on from there, and
    refusing that would refuse the rest of the run.
    """

    def __init__(self, sample_rate_hz: float) -> None:
        self.sample_rate_hz = sample_rate_hz
        self.first_sequence: int | None = None
        self.latest_s = 0.0
        self.dropped: dict[str, int] = {}
        self._last_raw = 0
        self._refused_ahead: int | None = None  # the last packet refused as too far ahead
        self._unwrapped = 0
        self._last_wall_s = 0.0
        self._recent: collections.deque[tuple[float, float]] = collections.deque(
            maxlen=_HISTORY_BURSTS)
        self._fit: tuple[float, float] | None = None  # (rate, best intercept) of _recent

    def seconds(self, sequences: np.ndarray, wall_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(seconds since the run's first sample, kept) for one burst of sequences arrived
        at wall_s: `kept` marks the samples that moved the clock, t_s holds only theirs."""
        kept = np.zeros(len(sequences), dtype=bool)
        t_s: list[int] = []
        max_gap = self._max_forward_gap(wall_s)
        for index, raw in enumerate(int(s) for s in sequences):
            if self.first_sequence is None:
                self.first_sequence = self._last_raw = raw
            elif (reason := self._refusal(raw, max_gap)) is not None:
                self.dropped[reason] = self.dropped.get(reason, 0) + 1
                continue
            else:
                self._unwrapped += (raw - self._last_raw) % _SEQUENCE_MODULO
                self._last_raw, self._refused_ahead = raw, None
            kept[index] = True
            t_s.append(self._unwrapped)
        times_s = np.array(t_s, dtype=float) / self.sample_rate_hz
        if len(times_s):
            self.latest_s = float(times_s[-1])
            self._last_wall_s = wall_s
            self._recent.append((wall_s, self.latest_s))
            while self._recent[0][0] < wall_s - _HISTORY_WALL_S:
                self._recent.popleft()
            self._fit = None
        return times_s, kept

    def _refusal(self, raw: int, max_gap: int) -> str | None:
        gap = (raw - self._last_raw) % _SEQUENCE_MODULO
        if gap == 0:
            return "duplicate"
        if gap >= _SEQUENCE_MODULO // 2:  # behind the newest
            behind = _SEQUENCE_MODULO - gap
            return "reordered" if behind <= self.sample_rate_hz else "replayed"
        follows_refused = (self._refused_ahead is not None
                           and raw == (self._refused_ahead + 1) % _SEQUENCE_MODULO)
        if gap > max_gap and not follows_refused:
            self._refused_ahead = raw
            return "replayed"
        return None

    def _max_forward_gap(self, wall_s: float) -> int:
        """How far the counter can have moved since the last kept packet: the time since,
        at the clock's rate, with room for a late burst; half the counter until the rate
        is known."""
        if not self.running:
            return _SEQUENCE_MODULO // 2 - 1
        elapsed_s = self.line()[0] * max(wall_s - self._last_wall_s, 0.0)
        allowed_s = _GAP_RATE_MARGIN * elapsed_s + _GAP_SLACK_S
        return min(int(allowed_s * self.sample_rate_hz), _SEQUENCE_MODULO // 2 - 1)

    @property
    def running(self) -> bool:
        """True once the bursts span enough wall time to tell the clock's rate."""
        return len(self._recent) >= _MIN_RATE_BURSTS and (
            self._recent[-1][0] - self._recent[0][0] >= _MIN_RATE_SPAN_WALL_S)

    def now_s(self, wall_s: float) -> float:
        """WIMU time at wall_s: the best of the recent bursts advanced at the clock's rate.

        A burst can only arrive after its samples were taken, so each one advanced to wall_s
        is a lower bound on the WIMU's time then; the largest is the best. On a starved host
        the newest bursts may all be a backlog read late; an older prompt one still holds.
        """
        if not self.running:
            return self.latest_s
        rate, intercept_s = self.line()
        return intercept_s + rate * wall_s

    def line(self) -> tuple[float, float]:
        """(rate, intercept): WIMU time <= intercept + rate * wall for the recent bursts,
        touching the best of them."""
        if self._fit is None:
            bursts = np.array(self._recent)
            rate = self._rate(bursts[:, 0], bursts[:, 1])
            self._fit = rate, float(np.max(bursts[:, 1] - rate * bursts[:, 0]))
        return self._fit

    @staticmethod
    def _rate(wall_s: np.ndarray, device_s: np.ndarray) -> float:
        """WIMU seconds per wall second, between the least delayed burst of each half.

        The first and last bursts would do on a quiet host, but one late burst (a backlog
        the device sent after the port was flushed, a starved reader) at either end skews
        that slope. Against a line of the right slope, a late burst lies low: the least
        delayed burst of each half is the highest one, found again with the better slope.
        """
        half = len(wall_s) // 2
        i0, i1 = 0, len(wall_s) - 1
        rate = (device_s[i1] - device_s[i0]) / (wall_s[i1] - wall_s[i0])
        for _ in range(_RATE_REFINEMENTS):
            lifted = device_s - rate * wall_s
            i0, i1 = int(np.argmax(lifted[:half])), half + int(np.argmax(lifted[half:]))
            if wall_s[i1] - wall_s[i0] < _MIN_RATE_SPAN_WALL_S / 4:
                break  # too close to measure a slope: keep the last one
            rate = (device_s[i1] - device_s[i0]) / (wall_s[i1] - wall_s[i0])
        return float(rate)


class ProgramClock:
    """The controller's program time (seconds since EXEC) mapped onto WIMU time.

    Each status line keeps its program time and its arrival (wall) time, and is dated only
    when asked, by the device clock's line as it stands then: a line that came while the
    WIMU's bursts were a late backlog is dated by the prompt bursts around it, before and
    after, once they are known. A controller that reports no time is followed by arrival:
    its lines are dated by the WIMU's "now" when they came, and the offset stays 0.
    """

    def __init__(self, device: DeviceClock) -> None:
        self._device = device
        self._lines: collections.deque[tuple[float, float]] = collections.deque(
            maxlen=_RECENT_STATUS_LINES)
        self._by_arrival = False
        self._dated: tuple[int, tuple[float, float], float] | None = None  # (lines, line, offset)
        self._added = 0

    @property
    def ready(self) -> bool:
        """True once program times can be mapped onto WIMU time."""
        return self._by_arrival or (bool(self._lines) and self._device.running)

    def date(self, program_time_s: float | None, wall_s: float) -> float:
        """The program time of a line that arrived at wall_s (None: the line has none)."""
        if program_time_s is None:
            self._by_arrival = True
            return self._device.now_s(wall_s)
        self._lines.append((wall_s, program_time_s))
        self._added += 1
        return program_time_s

    @property
    def offset_s(self) -> float:
        """WIMU time minus program time: a low quantile of the recent lines' offsets, each
        line's being the WIMU's time at its arrival less its program time.

        Most lines come promptly and a few late (those lie above); the low quantile sits at
        the prompt lines' edge, and is not thrown by a lone line stamped early.
        """
        if not self._lines or not self._device.running:
            return 0.0
        line = self._device.line()
        if self._dated is None or self._dated[:2] != (self._added, line):
            rate, intercept_s = line
            lines = np.array(self._lines)
            self._dated = self._added, line, intercept_s + float(
                np.quantile(rate * lines[:, 0] - lines[:, 1], _OFFSET_QUANTILE))
        return self._dated[2]

    def device_s(self, program_time_s: float) -> float:
        """WIMU time of a program time."""
        return program_time_s + self.offset_s


class SampleRecord:
    """The run's samples not yet filed, and the rates the controller reported meanwhile."""

    def __init__(self) -> None:
        self._t_s: list[np.ndarray] = []
        self._codes: list[np.ndarray] = []
        self._status_program_s: list[float] = []
        self._status_rate_dps: list[float] = []

    def add_samples(self, t_s: np.ndarray, codes: np.ndarray) -> None:
        self._t_s.append(t_s)
        self._codes.append(codes)

    def add_status(self, program_time_s: float, rate_dps: float) -> None:
        self._status_program_s.append(program_time_s)
        self._status_rate_dps.append(rate_dps)

    def cut(self, from_s: float, until_s: float, clock: ProgramClock
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t_s, table_rate_dps, codes) of the samples with from_s <= t < until_s; every
        sample before until_s is then forgotten (windows come in WIMU-time order).

        Each sample's table rate is the one the controller reported last before it, both
        in WIMU time (0 before the first report: the table was at rest before the program).
        """
        if not self._t_s:
            return np.empty(0), np.empty(0), np.empty((0, len(CHANNELS)), dtype=np.int32)
        t_s, codes = np.concatenate(self._t_s), np.concatenate(self._codes)
        keep = (t_s >= from_s) & (t_s < until_s)
        later = t_s >= until_s
        self._t_s, self._codes = [t_s[later]], [codes[later]]
        status_s = np.array(self._status_program_s) + clock.offset_s
        rates_dps = np.array([0.0, *self._status_rate_dps])
        t_kept = t_s[keep]
        table_rate_dps = rates_dps[np.searchsorted(status_s, t_kept, side="right")]
        # Keep the last report before the cut: it is the rate of the samples right after it.
        first_kept = max(int(np.searchsorted(status_s, until_s, side="right")) - 1, 0)
        del self._status_program_s[:first_kept], self._status_rate_dps[:first_kept]
        return t_kept, table_rate_dps, codes[keep]


"""Simulated time shared by the simulated turntable and WIMU.

`time_scale` K makes simulated seconds pass K times faster than wall seconds, so a 5-minute
test program runs in 300/K s while every physical quantity stays in simulated units.
"""
from __future__ import annotations

import time


class SimClock:
    def __init__(self, time_scale: float = 1.0) -> None:
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0, got {time_scale!r}")
        self.time_scale = float(time_scale)
        self._t0_wall_s = time.monotonic()

    def now_s(self) -> float:
        """Simulated seconds since the clock started."""
        return (time.monotonic() - self._t0_wall_s) * self.time_scale

    def wall_seconds(self, sim_s: float) -> float:
        """Wall seconds that `sim_s` simulated seconds take."""
        return sim_s / self.time_scale

    def sleep(self, sim_s: float) -> None:
        if sim_s > 0:
            time.sleep(sim_s / self.time_scale)

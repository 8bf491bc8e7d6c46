"""The stimulus of each step: the table rate during the dwell, and what it does to the unit.

rate:        x = table rate [deg/s]
centripetal: x = centripetal_sign * w^2 * r / g0 [g], w in rad/s (the paper prints "w r^2";
             the physics is w^2 r)

Which table rate: every sample carries the rate of the controller's latest status line, a
snapshot of a rate that ripples by a few hundredths of a deg/s, held until the next line
(and a line from the end of the settling transient can be held for many samples). A stepper
table's mean rate over a whole dwell is its commanded rate, counted off a crystal clock. So the
commanded rate is used when the reports confirm it (their median within RATE_AGREEMENT of
it); otherwise the table did not do what it was told (a slipping or closed-loop table) and the
reports' median is used. A step's `stimulus_source` says which.
"""
from __future__ import annotations

import numpy as np

from app.contracts.units import STANDARD_GRAVITY_M_S2

# Reports within 0.1 deg/s + 0.05 % of the command confirm it (status ripple and resolution
# are a few hundredths of a deg/s; a table 0.1 % off its command fails the check at 300 deg/s).
RATE_AGREEMENT_DPS = 0.1
RATE_AGREEMENT_FRACTION = 5e-4

STIMULUS_UNIT = {"rate": "deg/s", "centripetal": "g"}
STIMULUS_KIND = {"rate": "gyroscope", "centripetal": "accelerometer"}


def dwell_rate_dps(table_rate_dps: np.ndarray, commanded_rate_dps: float) -> tuple[float, str]:
    """(rate, "commanded" | "reported") of one step's dwell."""
    if table_rate_dps.size == 0:
        return float(commanded_rate_dps), "commanded"
    reported = float(np.median(table_rate_dps))
    tolerance = RATE_AGREEMENT_DPS + RATE_AGREEMENT_FRACTION * abs(commanded_rate_dps)
    if abs(reported - commanded_rate_dps) <= tolerance:
        return float(commanded_rate_dps), "commanded"
    return reported, "reported"


def centripetal_g(rate_dps: float, radius_m: float, centripetal_sign: int) -> float:
    return float(centripetal_sign * np.deg2rad(rate_dps) ** 2 * radius_m / STANDARD_GRAVITY_M_S2)


def step_stimulus(table_rate_dps: np.ndarray, commanded_rate_dps: float, stimulus: str,
                  radius_m: float | None = None,
                  centripetal_sign: int | None = None) -> tuple[float, str]:
    """(x, source of the rate) of one step."""
    rate_dps, source = dwell_rate_dps(table_rate_dps, commanded_rate_dps)
    if stimulus == "rate":
        return rate_dps, source
    if stimulus == "centripetal":
        if radius_m is None or centripetal_sign is None:
            raise ValueError("a centripetal step needs radius_m and centripetal_sign")
        return centripetal_g(rate_dps, radius_m, centripetal_sign), source
    raise ValueError(f"stimulus {stimulus!r}: the engine calibrates 'rate' or 'centripetal' runs")

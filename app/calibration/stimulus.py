"""The stimulus of each step, from the table rate the controller reported during the step.

rate:        x = mean table rate [deg/s]
centripetal: x = centripetal_sign * mean(w^2) * r / g0 [g], w in rad/s (the paper prints
             "w r^2"; the physics is w^2 r). Averaging w^2, not w, keeps rate ripple from
             biasing the acceleration low.
"""
from __future__ import annotations

import numpy as np

STANDARD_GRAVITY_M_PER_S2 = 9.80665


def rate_stimulus_dps(table_rate_dps: np.ndarray) -> float:
    return float(np.mean(table_rate_dps))


def centripetal_stimulus_g(table_rate_dps: np.ndarray, radius_m: float, centripetal_sign: int) -> float:
    omega_rad_s = np.deg2rad(np.asarray(table_rate_dps, dtype=np.float64))
    return float(centripetal_sign * np.mean(omega_rad_s ** 2) * radius_m / STANDARD_GRAVITY_M_PER_S2)


def step_stimulus(table_rate_dps: np.ndarray, stimulus: str, radius_m: float | None = None,
                  centripetal_sign: int | None = None) -> float:
    if stimulus == "rate":
        return rate_stimulus_dps(table_rate_dps)
    if stimulus == "centripetal":
        return centripetal_stimulus_g(table_rate_dps, radius_m, centripetal_sign)
    raise ValueError(f"stimulus {stimulus!r}: the engine calibrates 'rate' or 'centripetal' runs")


STIMULUS_UNIT = {"rate": "deg/s", "centripetal": "g"}
STIMULUS_KIND = {"rate": "gyroscope", "centripetal": "accelerometer"}

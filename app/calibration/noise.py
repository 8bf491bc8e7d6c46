"""Noise of the zero-stimulus dwell: overlapping Allan deviation (allantools).

Conventions (IEEE Std 952): the random walk coefficient N is the Allan deviation on its
tau^-1/2 line read at tau = 1 s (angle random walk for a gyro); bias instability B is the
minimum of the Allan deviation divided by 0.664, reported with the tau of that minimum. A dwell
of a few seconds rarely reaches the flat floor, so when the minimum sits at the longest tau the
figure is an upper bound and `bias_instability_bounded_by_dwell` says so.
"""
from __future__ import annotations

import numpy as np

from app.contracts.calibration import Noise

# IEEE 952 flicker floor: sigma_min = sqrt(2 ln 2 / pi) B = 0.664 B.
FLICKER_FLOOR = 0.664


def allan_noise(rate: np.ndarray, sample_rate_hz: float, unit: str) -> Noise | None:
    """Noise figures of one channel's dwell already converted to input units (e.g. deg/s)."""
    # Imported here: it imports scipy, ~2 s of CPU that a server need not spend at its start.
    import allantools

    rate = np.asarray(rate, dtype=np.float64)
    if rate.size < 8:
        return None
    taus_s, adev, _, _ = allantools.oadev(rate, rate=sample_rate_hz, data_type="freq",
                                          taus="octave")
    if taus_s.size == 0:
        return None
    # White noise dominates the shortest taus: fit N on the tau^-1/2 line through the first
    # octaves and read it at 1 s, so a dwell shorter than 2 s still gives N.
    white = slice(0, max(1, min(3, taus_s.size)))
    random_walk = float(np.exp(np.mean(np.log(adev[white] * np.sqrt(taus_s[white])))))
    i_min = int(np.argmin(adev))
    bias_instability = float(adev[i_min] / FLICKER_FLOOR)
    gyro = unit == "deg/s"  # the gyro trade units: deg/sqrt(h) and deg/h
    return Noise(
        convention="IEEE 952: N = Allan deviation on the tau^-1/2 line at tau = 1 s; "
                   "B = min Allan deviation / 0.664",
        dwell_s=rate.size / sample_rate_hz,
        random_walk=random_walk, random_walk_unit=f"{unit}*sqrt(s)", random_walk_tau_s=1.0,
        bias_instability=bias_instability, bias_instability_unit=unit,
        bias_instability_tau_s=float(taus_s[i_min]),
        bias_instability_bounded_by_dwell=i_min == taus_s.size - 1,
        allan_tau_s=tuple(float(t) for t in taus_s),
        allan_deviation=tuple(float(a) for a in adev),
        angle_random_walk_deg_per_sqrt_h=random_walk * 60.0 if gyro else None,
        bias_instability_deg_per_h=bias_instability * 3600.0 if gyro else None)

"""Azimuth validation (the paper's Table III): integrate a gyro channel through known stops.

The azimuth program moves the table 0-180-0-360-180-0 degrees and pauses at each stop; every
sample is kept, so the integral of the converted rate from the start is the unit's idea of
the table angle. Read at the end of each pause it is compared with the commanded stop, once
with the datasheet conversion and once with the calibrated one.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from app.contracts.rundir import StepData

# A spike is a lone sample this many robust sigmas off the line through its two neighbours.
# Whole-step median rules do not fit here (the rate ramps within a step), and neither does
# "far from both neighbours": on a ramp the neighbours differ by tens of lsb themselves.
SPIKE_MADS = 8.0
MIN_SCALE_LSB = 1.0


def spike_mask(codes: np.ndarray) -> np.ndarray:
    """True for single-sample glitches: off the line through both neighbours, on one side."""
    codes = np.asarray(codes, dtype=np.float64)
    mask = np.zeros(codes.size, dtype=bool)
    if codes.size < 3:
        return mask
    left, right = codes[1:-1] - codes[:-2], codes[1:-1] - codes[2:]
    bend = (left + right) / 2  # distance from the neighbours' midpoint
    scale = max(1.4826 * np.median(np.abs(bend - np.median(bend))), MIN_SCALE_LSB)
    mask[1:-1] = (np.abs(bend) > SPIKE_MADS * scale) & (np.sign(left) == np.sign(right)) & (
        np.minimum(np.abs(left), np.abs(right)) > np.abs(bend) / 2)  # not a spike's neighbour
    return mask


def integrated_angle_deg(t_s: np.ndarray, codes: np.ndarray, zero_offset_lsb: float,
                         sensitivity: float, axis_sign: int = 1) -> np.ndarray:
    """Cumulative angle [deg] at every sample; spikes are replaced by their neighbours' mean."""
    codes = np.asarray(codes, dtype=np.float64).copy()
    spikes = np.flatnonzero(spike_mask(codes))
    codes[spikes] = (codes[spikes - 1] + codes[spikes + 1]) / 2
    rate_dps = axis_sign * (codes - zero_offset_lsb) / sensitivity
    steps_deg = np.diff(t_s) * (rate_dps[1:] + rate_dps[:-1]) / 2  # trapezoid
    return np.concatenate(([0.0], np.cumsum(steps_deg)))


def azimuth_errors(steps: list[StepData], stop_angles_deg: list[float], column: int,
                   datasheet: tuple[float, float], calibrated: tuple[float, float],
                   axis_sign: int = 1) -> list[dict[str, Any]]:
    """Angle error at each stop for two conversions, each (zero_offset_lsb, sensitivity)."""
    if len(stop_angles_deg) != len(steps):
        raise ValueError(f"expected one stop angle per step: {len(steps)} steps, "
                         f"{len(stop_angles_deg)} stop angles")
    t_s = np.concatenate([s.t_s for s in steps])
    codes = np.concatenate([s.codes[:, column] for s in steps])
    ends = np.cumsum([s.t_s.size for s in steps]) - 1
    angles = {}
    for name, conversion in (("datasheet", datasheet), ("calibrated", calibrated)):
        angle = integrated_angle_deg(t_s, codes, *conversion, axis_sign)
        angles[name] = stop_angles_deg[0] + angle - angle[ends[0]]
    rows = []
    for step, stop_deg, end in zip(steps, stop_angles_deg, ends, strict=True):
        row = {"index": step.index, "stop_angle_deg": stop_deg}
        for name, angle in angles.items():
            row[f"{name}_deg"] = float(angle[end])
            row[f"{name}_error_deg"] = float(angle[end] - stop_deg)
        rows.append(row)
    return rows

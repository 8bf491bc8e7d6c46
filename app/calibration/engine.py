"""The calibration of one run: every channel the stimulus excites, step by step to a line.

The order follows the method: stimulus of each step, step statistics with glitch screening and
saturation, linear range, the line with the bias followed in time (drift.py, walk.py), figures
of merit, the uncertainty budget (budget.py), noise of the zero-stimulus dwell; then the figures
that compare channels (cross-axis, gain ratio of the two gyro outputs).
"""
from __future__ import annotations

import math

import numpy as np

from app.contracts.calibration import (
    ALIGNED,
    CROSS_AXIS,
    Bias,
    ChannelCalibration,
    CrossAxis,
    ExcludedStep,
    GainRatio,
    StepResult,
)
from app.contracts.rundir import RunData

from .budget import channel_budgets, station_settings
from .datasheet import channel_axis_family, datasheet_conversion
from .drift import (
    detrended_means,
    drift_record,
    fit_drift,
    poor_fit_flag,
    run_temperature,
    step_mid_times_s,
    step_temperatures_degC,
)
from .linear_range import (
    DEFAULT_SLOPE_THRESHOLD,
    LinearRange,
    robust_linear_range,
    slope_threshold_range,
)
from .metrics import asymmetry_pct, bias_input_units, nonlinearity_pct_fs, radius_share, ratio
from .noise import allan_noise
from .step_stats import StepStats, glitch_mask, step_statistics
from .stimulus import STIMULUS_KIND, STIMULUS_UNIT, step_stimulus

ALGORITHM_VERSION = "wimucal-cal/2"
METHODS = ("robust", "slope")
MIN_STEPS = 3
# A gyro output's axis and range are both in its name; these are the two ranges.
GAIN_RATIO_FAMILIES = ("gyro_440", "gyro_2000")


class CalibrationError(ValueError):
    """The run cannot be calibrated as asked (wrong stimulus, too few usable steps, ...)."""


def _finite(value: float) -> float | None:
    """The record holds no NaN or infinity (they are not JSON): a missing figure is None."""
    return float(value) if math.isfinite(value) else None


def run_stimuli(run: RunData) -> tuple[np.ndarray, list[str]]:
    """x of every step along the aligned axis's positive direction, and its rate's source.

    For a rate run x = aligned_sign * table rate, so a unit mounted upside down still gets a
    positive sensitivity for its own axis; centripetal_sign already does this for a radius.
    """
    header = run.header
    stimulus = header["stimulus"]
    if stimulus not in STIMULUS_KIND:
        raise CalibrationError(f"{run.path / 'run.json'}: stimulus {stimulus!r} is not a "
                               "calibration run (expected 'rate' or 'centripetal')")
    sign = 1 if stimulus == "centripetal" else int(header.get("aligned_sign") or 1)
    pairs = [step_stimulus(s.table_rate_dps, s.commanded_rate_dps, stimulus,
                           header.get("radius_m"), header.get("centripetal_sign"))
             for s in run.steps]
    return np.array([sign * x for x, _ in pairs]), [source for _, source in pairs]


def find_linear_range(x: np.ndarray, stats: list[StepStats], method: str,
                      threshold: float | None, run: RunData) -> LinearRange:
    y = detrended_means(run, x, np.array([s.mean_lsb for s in stats]))
    sigma = np.array([s.stderr_lsb for s in stats])
    saturated = np.array([s.saturated for s in stats])
    usable = np.array([s.n >= 2 and np.isfinite(s.stderr_lsb) and s.stderr_lsb > 0 for s in stats])
    if method == "robust":
        return robust_linear_range(x, y, sigma, saturated, usable)
    if method == "slope":
        return slope_threshold_range(x, y, usable, DEFAULT_SLOPE_THRESHOLD
                                     if threshold is None else threshold)
    raise CalibrationError(f"method {method!r}: expected one of {', '.join(METHODS)}")


def zero_dwell(x: np.ndarray, codes: list[np.ndarray], in_range: np.ndarray) -> np.ndarray | None:
    """Glitch-free codes of the longest in-range step at the smallest |stimulus|."""
    candidates = [i for i in np.flatnonzero(in_range)]
    if not candidates:
        return None
    smallest = min(abs(x[i]) for i in candidates)
    at_zero = [i for i in candidates if abs(x[i]) <= smallest + 1e-9]
    longest = max(at_zero, key=lambda i: codes[i].size)
    clean: np.ndarray = codes[longest][~glitch_mask(codes[longest])]
    return clean


def step_table(run: RunData, x: np.ndarray, sources: list[str], stats: list[StepStats],
               residual: np.ndarray, linear: LinearRange) -> tuple[StepResult, ...]:
    return tuple(
        StepResult(index=step.index, stimulus=float(x[i]), stimulus_source=sources[i],
                   mean_lsb=_finite(s.mean_lsb), std_lsb=_finite(s.std_lsb),
                   stderr_lsb=_finite(s.stderr_lsb), n=s.n, glitches=s.glitches,
                   saturated=s.saturated, residual_lsb=_finite(residual[i]),
                   used=bool(linear.in_range[i]), excluded_reason=linear.excluded.get(i))
        for i, (step, s) in enumerate(zip(run.steps, stats, strict=True)))


def borrowed_range(stats: list[StepStats], reference: ChannelCalibration) -> LinearRange:
    """The reference channel's linear range, for a channel whose own response is too small
    to find one (a cross-axis output under the slope rule: its local slopes are all noise)."""
    used = np.array([s.used for s in reference.steps])
    linear = LinearRange(in_range=used & np.array([not s.saturated for s in stats]))
    for i in np.flatnonzero(~linear.in_range):
        linear.excluded[int(i)] = ("saturated" if stats[i].saturated
                                   else f"outside the linear range of {reference.channel}")
    return linear


def calibrate_channel(run: RunData, name: str, x: np.ndarray, sources: list[str], *,
                      method: str = "robust",
                      threshold: float | None = None, radius_tolerance_m: float | None = None,
                      range_of: ChannelCalibration | None = None,
                      step_temps_degC: np.ndarray | None = None) -> ChannelCalibration:
    """One channel of a run, given the steps' stimuli x and their sources (run_stimuli).

    range_of: take the linear range from that channel's calibration instead of finding one.
    step_temps_degC: the steps' temperatures (drift.step_temperatures_degC), else computed.
    """
    if step_temps_degC is None:
        step_temps_degC = step_temperatures_degC(run)
    column = run.channel_index(name)
    channel = run.channels[column]
    codes = [s.codes[:, column] for s in run.steps]
    stats = step_statistics(codes)
    linear = (borrowed_range(stats, range_of) if range_of is not None
              else find_linear_range(x, stats, method, threshold, run))
    used = linear.in_range
    if used.sum() < MIN_STEPS or np.unique(x[used]).size < 2:
        raise CalibrationError(
            f"{run.path / 'run.json'}: channel {name}: too few usable steps in the linear range "
            f"({int(used.sum())}; need {MIN_STEPS} at two or more stimuli)")
    y = np.array([s.mean_lsb for s in stats])
    sigma = np.array([s.stderr_lsb for s in stats])
    fit = fit_drift(run, column, x, stats, used, step_temps_degC)
    offset, sensitivity = fit.estimates()
    range_min, range_max = float(x[used].min()), float(x[used].max())
    # Off the line with the bias of the step's own time: drift is not nonlinearity.
    residual = y - fit.sensitivity * x - fit.bias_at(step_mid_times_s(run))
    nonlinearity = nonlinearity_pct_fs(residual[used], fit.sensitivity, range_min, range_max)
    asymmetry = asymmetry_pct(x[used], y[used], sigma[used])
    nominal = datasheet_conversion(name)
    bias = None
    if nominal is not None:
        b = bias_input_units(offset, sensitivity, nominal[0])
        bias = Bias(value=b.value, stderr=b.stderr, unit=channel.unit,
                    relative_to_lsb=nominal[0])
    sample_rate_hz = float(run.header["sample_rate_hz"])
    dwell = zero_dwell(x, codes, used)
    noise = (allan_noise((dwell - dwell.mean()) / fit.sensitivity, sample_rate_hz, channel.unit)
             if dwell is not None and fit.sensitivity != 0 else None)
    radius = None
    settings = station_settings(run.header, radius_tolerance_m)
    radius_m = run.header.get("radius_m") if run.header["stimulus"] == "centripetal" else None
    if radius_m:
        radius = radius_share(sensitivity, float(radius_m), settings["radius_tolerance_m"])
    budgets = channel_budgets(run.header["stimulus"], sensitivity, offset, channel.unit,
                              settings, float(radius_m) if radius_m else None)
    flag = poor_fit_flag(fit)
    return ChannelCalibration(
        channel=name, unit=channel.unit, kind=channel.kind, stimulus=run.header["stimulus"],
        role=CROSS_AXIS, method=method,
        threshold=(threshold if threshold is not None else DEFAULT_SLOPE_THRESHOLD)
        if method == "slope" else None,
        zero_offset_lsb=offset.value, zero_offset_stderr=offset.stderr,
        sensitivity=sensitivity.value, sensitivity_stderr=sensitivity.stderr,
        offset_sensitivity_covariance=float(fit.covariance[0, 1]),
        range_min=range_min, range_max=range_max,
        nonlinearity_pct_fs=nonlinearity[0] if nonlinearity else None,
        nonlinearity_rms_pct_fs=nonlinearity[1] if nonlinearity else None,
        asymmetry_pct=asymmetry.value if asymmetry else None,
        asymmetry_stderr=asymmetry.stderr if asymmetry else None,
        chi2=float(fit.chi2), dof=fit.dof, n_steps_used=int(used.sum()),
        steps_excluded=tuple(ExcludedStep(run.steps[i].index, reason)
                             for i, reason in sorted(linear.excluded.items())),
        steps=step_table(run, x, sources, stats, residual, linear), bias=bias, noise=noise,
        radius=radius, drift=drift_record(fit), temperature=run_temperature(step_temps_degC),
        budgets=budgets, flags=(flag,) if flag else (),
        sample_rate_hz=sample_rate_hz,
        range_from_channel=range_of.channel if range_of is not None else None,
        algorithm_version=ALGORITHM_VERSION)


def aligned_axis(run: RunData, calibrations: list[ChannelCalibration], family: str) -> str:
    """The header's aligned axis, else the axis of the family's largest response."""
    axis = run.header.get("aligned_axis")
    if isinstance(axis, str) and axis in ("x", "y", "z"):
        return axis
    members = [c for c in calibrations if channel_axis_family(c.channel)[1] == family]
    largest = channel_axis_family(max(members, key=lambda c: abs(c.sensitivity)).channel)[0]
    if largest is None:
        raise CalibrationError(f"channel family {family!r} names no axis")
    return largest


def compare_channels(run: RunData,
                     calibrations: list[ChannelCalibration]) -> list[ChannelCalibration]:
    """Role, cross-axis % (of the same family's aligned channel) and 440/2000 gain ratio."""
    families = {channel_axis_family(c.channel)[1] for c in calibrations}
    compared = list(calibrations)
    for family in families:
        axis = aligned_axis(run, calibrations, family)
        reference = next((c for c in calibrations
                          if channel_axis_family(c.channel) == (axis, family)), None)
        for i, c in enumerate(compared):
            c_axis, c_family = channel_axis_family(c.channel)
            if c_family != family:
                continue
            if c_axis == axis:
                compared[i] = c.replace(role=ALIGNED)
                continue
            # Its sensitivity here is the coupling from the aligned axis, not its own scale:
            # figures in its own input units or of its own span would be nonsense.
            cross_axis = None
            if reference is not None:
                share = ratio(c.sensitivity_estimate, reference.sensitivity_estimate)
                cross_axis = CrossAxis(100 * share.value, 100 * share.stderr, reference.channel)
            compared[i] = c.replace(bias=None, noise=None, nonlinearity_pct_fs=None, budgets=(),
                                    nonlinearity_rms_pct_fs=None, asymmetry_pct=None,
                                    asymmetry_stderr=None, cross_axis_pct=cross_axis)
    by_name = {c.channel: i for i, c in enumerate(compared)}
    for axis in ("x", "y", "z"):
        fine_i, coarse_i = by_name.get(f"gyro_{axis}_440"), by_name.get(f"gyro_{axis}_2000")
        if fine_i is None or coarse_i is None or compared[fine_i].role != ALIGNED:
            continue  # a cross-axis response is too small for a meaningful ratio
        fine, coarse = compared[fine_i], compared[coarse_i]
        gain = ratio(fine.sensitivity_estimate, coarse.sensitivity_estimate)
        ratio_record = GainRatio(gain.value, gain.stderr, (fine.channel, coarse.channel))
        compared[fine_i] = fine.replace(gain_ratio_440_2000=ratio_record)
        compared[coarse_i] = coarse.replace(gain_ratio_440_2000=ratio_record)
    return compared


def calibrate_run(run: RunData, *, method: str = "robust", threshold: float | None = None,
                  channels: list[str] | None = None,
                  radius_tolerance_m: float | None = None) -> list[ChannelCalibration]:
    """Calibrate the named channels, or every channel whose kind the stimulus excites."""
    if method not in METHODS:
        raise CalibrationError(f"method {method!r}: expected one of {', '.join(METHODS)}")
    x, sources = run_stimuli(run)
    kind = STIMULUS_KIND[run.header["stimulus"]]
    for name in channels or []:
        found = run.channels[run.channel_index(name)]
        if found.kind != kind:
            raise CalibrationError(
                f"{run.path / 'run.json'}: channel {name} is a {found.kind}; a "
                f"{run.header['stimulus']} run calibrates {kind} channels "
                f"({STIMULUS_UNIT[run.header['stimulus']]})")
    if channels is None:
        channels = [c.name for c in run.channels if c.kind == kind]
    calibrations: list[ChannelCalibration] = []
    unresolved: dict[str, CalibrationError] = {}
    temps = step_temperatures_degC(run)
    for name in channels:
        try:
            calibrations.append(calibrate_channel(run, name, x, sources, method=method,
                                                  threshold=threshold,
                                                  radius_tolerance_m=radius_tolerance_m,
                                                  step_temps_degC=temps))
        except CalibrationError as exc:
            unresolved[name] = exc
    # A channel without a range of its own (a cross-axis output is all noise to the slope
    # rule) is fitted over the range of its family's aligned channel, if that one was found.
    for name, error in unresolved.items():
        family = channel_axis_family(name)[1]
        members = [c for c in calibrations if channel_axis_family(c.channel)[1] == family]
        axis = aligned_axis(run, members, family) if members else None
        reference = next((c for c in members if channel_axis_family(c.channel)[0] == axis), None)
        if reference is None:
            raise error
        calibrations.append(calibrate_channel(run, name, x, sources, method=method,
                                              threshold=threshold,
                                              radius_tolerance_m=radius_tolerance_m,
                                              range_of=reference, step_temps_degC=temps))
    order = {name: i for i, name in enumerate(channels)}
    calibrations.sort(key=lambda c: order[c.channel])
    return compare_channels(run, calibrations)

"""Monte Carlo of the unit model against the simulator's truth (shared by the test and bench/).

Each unit is agent.sim.wimu.UnitTruth.from_seed(seed) with its gyro and accelerometer
misalignment off-diagonals redrawn uniform in +-MISALIGNMENT_MAX (the issue's "up to
+-0.02") and everything else as drawn: the default g-sensitivity, bias random walk,
temperature drift as the unit warms up, cubic nonlinearity, noise and rounding. The whole
calibration plan (app.contracts.plan) is simulated in memory, without ptys, as the capture
records it: one SensorModel for the whole plan (so the walk and the temperature run on
between runs), each step's samples after the ramp, the controller's settle time and the
capture's settle_s, the table angle integrated (the magnetometer sees Earth's field turn),
REMOUNT_S between runs for the operator. Nothing is switched off.

Truth, from the simulator's parameters and state, never from the method under test:
- misalignment M and scale K: UnitTruth's matrices and sensitivities (tangent at zero);
- biases: the zero-input code at the end of the plan: offset + tempco (T_end - 25 degC) + the
  SensorModel's walk state then (`bias_walk_lsb`);
- the (1,1,1) check: noiseless codes (expected_codes plus that walk) of a rotation of
  RATE_CHECK_DPS about (1,1,1)/sqrt(3), gravity along the axis, through apply_unit; three
  figures per unit: the rate error with the bias of the plan's end; from +w and -w, where
  the bias and the g-sensitivity term cancel (K, M and the unit's cubic); and that on codes
  less the unit's own cubic (K and M alone: the nonlinearity stays per channel);
- |B|: noiseless magnetometer codes over FIELD_DIRECTIONS random orientations in Earth's
  field through apply_unit, their magnitudes' spread.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

from agent.sim.wimu import EARTH_FIELD_GAUSS, SensorModel, UnitTruth, kinematics
from app.calibration import calibrate_run
from app.calibration.unit import apply_unit, fit_unit_with_pairs
from app.contracts.calibration import ChannelCalibration
from app.contracts.channels import CHANNEL_NAMES, CHANNELS
from app.contracts.orientation import Mount
from app.contracts.plan import PLANS, CalibrationPlan
from app.contracts.profiles import PROGRAM_ACCEL_DPS2, PROGRAM_SETTLE_S, get_profile
from app.contracts.rundir import Channel, RunData, StepData
from app.contracts.unit_calibration import UnitCalibration

SAMPLE_RATE_HZ = 200.0
MISALIGNMENT_MAX = 0.02
REMOUNT_S = 40.0          # the operator re-mounts the unit between runs
POWER_ON_S = 60.0         # the plan starts a minute after the unit is switched on
CAPTURE_SETTLE_S = 0.25   # the capture's default settle_s at each end of a step
# The (1,1,1) check's rate per gyro range: each axis then sees ~0.4 of its output's full
# scale (173 of 440, 866 of 2000 deg/s).
RATE_CHECK_DPS = {"gyro_440": 300.0, "gyro_2000": 1500.0}
FIELD_DIRECTIONS = 2000
DEVICE_MODEL = "tyndall-imu-v3"
EPOCH = datetime(2025, 1, 6, 9, 0, tzinfo=UTC)


def make_unit(seed: int) -> UnitTruth:
    truth = UnitTruth.from_seed(seed)
    rng = np.random.default_rng([seed, 11])
    for name in ("gyro_misalignment", "acc_misalignment"):
        matrix = np.eye(3) + rng.uniform(-MISALIGNMENT_MAX, MISALIGNMENT_MAX, (3, 3))
        np.fill_diagonal(matrix, 1.0)
        setattr(truth, name, matrix)
    return truth


@dataclass
class SimulatedPlan:
    truth: UnitTruth
    model: SensorModel
    runs: list[RunData]
    end_s: float                       # the unit's clock at the plan's last sample
    walk_end_lsb: np.ndarray


def _run(truth: UnitTruth, model: SensorModel, profile_name: str, orientation: str,
         radius_m: float | None, start_s: float, angle_deg: float, run_id: str,
         heading_deg: float) -> tuple[RunData, float, float]:
    """The run, the unit's clock when the table is back at rest, and its last sample's time."""
    profile = get_profile(profile_name)
    mount = Mount.parse(orientation)
    t_parts, rate_parts, angle_parts, index = [], [], [], []
    now_s, rate_now = start_s, 0.0
    for i, step in enumerate(profile.steps(radius_m)):
        ramp_s = abs(step.commanded_rate_dps - rate_now) / PROGRAM_ACCEL_DPS2
        angle_deg += (step.commanded_rate_dps + rate_now) / 2 * ramp_s
        now_s += ramp_s
        rate_now = step.commanded_rate_dps
        window_s = step.dwell_s + PROGRAM_SETTLE_S
        first = math.ceil((now_s + PROGRAM_SETTLE_S + CAPTURE_SETTLE_S) * SAMPLE_RATE_HZ)
        last = math.floor((now_s + window_s - CAPTURE_SETTLE_S) * SAMPLE_RATE_HZ)
        t = np.arange(first, last + 1) / SAMPLE_RATE_HZ
        t_parts.append(t)
        rate_parts.append(np.full(t.size, rate_now))
        angle_parts.append(angle_deg + rate_now * (t - now_s))
        index.append(np.full(t.size, i))
        angle_deg += rate_now * window_s
        now_s += window_s
    now_s += abs(rate_now) / PROGRAM_ACCEL_DPS2
    t_s, rate_dps = np.concatenate(t_parts), np.concatenate(rate_parts)
    omega, force, field = kinematics(mount, radius_m or 0.0, 0.0, np.concatenate(angle_parts),
                                     rate_dps, np.zeros(t_s.size), heading_deg=heading_deg)
    codes = model.sample(t_s, omega, force, field, truth.temperature_degC(t_s)).astype(np.int64)
    index_all = np.concatenate(index)
    run_t0 = t_s[0]
    steps = [StepData(i, float(profile.steps(radius_m)[i].commanded_rate_dps),
                      t_s[index_all == i] - run_t0, rate_dps[index_all == i],
                      codes[index_all == i]) for i in range(len(t_parts))]
    stimulus = profile.stimulus
    axis, sign = mount.aligned("centripetal" if stimulus == "centripetal" else "rate")
    header = {"format": "wimucal-run/1", "run_id": run_id, "device_serial": truth.serial,
              "device_model": DEVICE_MODEL, "unit_id": truth.unit_id, "stimulus": stimulus,
              "profile": profile_name, "program": profile.program,
              "orientation": str(mount), "aligned_axis": axis, "aligned_sign": sign,
              "radius_m": radius_m if stimulus == "centripetal" else None,
              "centripetal_sign": sign if stimulus == "centripetal" else None,
              "sample_rate_hz": SAMPLE_RATE_HZ,
              "started_at": (EPOCH + timedelta(seconds=run_t0)).isoformat()}
    run = RunData(Path(run_id), header, [Channel(*c) for c in CHANNELS], steps)
    return run, now_s, float(t_s[-1])


def simulate_plan(truth: UnitTruth, seed: int, plan: CalibrationPlan | None = None,
                  remount_s: float = REMOUNT_S) -> SimulatedPlan:
    plan = plan or PLANS[DEVICE_MODEL]
    model = SensorModel(truth, SAMPLE_RATE_HZ, seed=seed)
    rng = np.random.default_rng([seed, 12])
    now_s, runs, last_sample_s = POWER_ON_S, [], POWER_ON_S
    for n, (profile, orientation, radius_m, _) in enumerate(plan.runs()):
        run, now_s, last_sample_s = _run(truth, model, profile, orientation, radius_m, now_s,
                             float(rng.uniform(0, 360)), f"r{n:02d}", float(rng.uniform(0, 360)))
        runs.append(run)
        now_s += remount_s
    return SimulatedPlan(truth, model, runs, last_sample_s, model.bias_walk_lsb)


def records_for(runs: list[RunData]) -> dict[str, list[ChannelCalibration]]:
    """The per-channel engine's records of the runs it calibrates (rate and centripetal)."""
    return {str(r.header["run_id"]): calibrate_run(r) for r in runs
            if r.header["stimulus"] in ("rate", "centripetal")}


@dataclass
class UnitErrors:
    seed: int
    misalignment_error: dict[str, np.ndarray]     # sensor -> (6,) estimate - truth
    misalignment_z: dict[str, np.ndarray]         # error / stated stderr
    scale_error_rel: dict[str, np.ndarray]        # (3,) relative
    scale_z: dict[str, np.ndarray]
    bias_error_lsb: dict[str, np.ndarray]
    bias_z: dict[str, np.ndarray]
    acc_bias_error_mg: np.ndarray
    rate_error_pct: dict[str, float]              # (1,1,1) rotation, per gyro range
    rate_pm_error_pct: dict[str, float]           # the same from +w and -w (bias and G a cancel)
    rate_linear_error_pct: dict[str, float]       # that, less the unit's cubic: K and M alone
    up_down_z: np.ndarray                         # every up-down pair statistic
    field_spread_pct: float                       # (max - min) / mean of |B|, %
    flags: int


def true_scales(truth: UnitTruth, names: tuple[str, ...]) -> np.ndarray:
    """K's truth: a gyro's tangent at zero; an accelerometer's secant through +-1 g (its
    reference is gravity, and its cubic is not identified by +-1 g alone)."""
    return np.array([truth.channels[n].sensitivity_lsb_per_unit
                     + (truth.channels[n].cubic_lsb_per_unit3 if n.startswith("acc") else 0.0)
                     for n in names])


def _truth_matrices(truth: UnitTruth, sensor: str) -> tuple[np.ndarray, np.ndarray]:
    names = {"acc": ("acc_x", "acc_y", "acc_z"),
             "gyro_440": ("gyro_x_440", "gyro_y_440", "gyro_z_440"),
             "gyro_2000": ("gyro_x_2000", "gyro_y_2000", "gyro_z_2000")}[sensor]
    scale = true_scales(truth, names)
    m = truth.acc_misalignment if sensor == "acc" else truth.gyro_misalignment
    return scale, m


def _true_bias(sim: SimulatedPlan, names: tuple[str, ...]) -> np.ndarray:
    temp = float(sim.truth.temperature_degC(np.array([sim.end_s]))[0])
    idx = [CHANNEL_NAMES.index(n) for n in names]
    channels = [sim.truth.channels[n] for n in names]
    return np.array([c.offset_lsb + c.temp_coeff_lsb_per_degC * (temp - 25.0)
                     for c in channels]) + sim.walk_end_lsb[idx]


def _noiseless(sim: SimulatedPlan, omega, force, field) -> np.ndarray:
    temp = sim.truth.temperature_degC(np.full(len(omega), sim.end_s))
    codes = sim.model.expected_codes(omega, force, field, temp)
    return codes + sim.walk_end_lsb


def evaluate(sim: SimulatedPlan, cal: UnitCalibration, pairs) -> UnitErrors:
    off = ~np.eye(3, dtype=bool)
    mis_err, mis_z, scale_err, scale_z, bias_err, bias_z = {}, {}, {}, {}, {}, {}
    for triad in (*cal.gyro, cal.accelerometer):
        scale, m_true = _truth_matrices(sim.truth, triad.sensor)
        m = np.array(triad.misalignment)
        stderr = np.array([[triad.stderr(f"M_{'xyz'[i]}{'xyz'[j]}") if i != j else 1.0
                            for j in range(3)] for i in range(3)])
        mis_err[triad.sensor] = (m - m_true)[off]
        mis_z[triad.sensor] = ((m - m_true) / stderr)[off]
        scale_err[triad.sensor] = np.array(triad.scale_lsb_per_unit) / scale - 1
        scale_z[triad.sensor] = (np.array(triad.scale_lsb_per_unit) - scale) / np.array(
            [triad.stderr(f"K_{a}") for a in "xyz"])
        true_b = _true_bias(sim, triad.channels)
        bias_err[triad.sensor] = np.array(triad.bias_lsb) - true_b
        bias_z[triad.sensor] = bias_err[triad.sensor] / np.array(
            [triad.stderr(f"b_{a}") for a in "xyz"])
    acc_scale, _ = _truth_matrices(sim.truth, "acc")
    axis = np.ones(3) / math.sqrt(3)
    rate_err, rate_pm_err, rate_linear_err = {}, {}, {}
    cubic = np.array([sim.truth.channels[n].cubic_lsb_per_unit3 for n in CHANNEL_NAMES])
    for triad in cal.gyro:
        omega = np.array([1.0, -1.0])[:, None] * RATE_CHECK_DPS[triad.sensor] * axis
        force, field = np.tile(axis, (2, 1)), np.tile([0.2, 0.0, -0.4], (2, 1))
        codes = _noiseless(sim, omega, force, field)
        cols = [CHANNEL_NAMES.index(n) for n in triad.channels]
        # The same codes less the triad's own cubic: what the linear model is asked to carry.
        inputs = sim.model.channel_inputs(omega, force, field, 25.0)
        linear = codes.copy()
        linear[:, cols] -= cubic[cols] * inputs[:, cols] ** 3
        measured, measured_linear = (apply_unit(cal, c)[:, cols] for c in (codes, linear))
        per_cent = 100 / RATE_CHECK_DPS[triad.sensor]
        rate_err[triad.sensor] = float(np.linalg.norm(measured[0] - omega[0]) * per_cent)
        rate_pm_err[triad.sensor] = float(np.linalg.norm((measured[0] - measured[1]) / 2
                                                         - omega[0]) * per_cent)
        rate_linear_err[triad.sensor] = float(np.linalg.norm(
            (measured_linear[0] - measured_linear[1]) / 2 - omega[0]) * per_cent)
    rng = np.random.default_rng([sim.truth.unit_id, 13])
    directions = rng.normal(size=(FIELD_DIRECTIONS, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    field = EARTH_FIELD_GAUSS * directions
    mag = apply_unit(cal, _noiseless(sim, np.zeros((FIELD_DIRECTIONS, 3)),
                                     np.tile([0.0, 0.0, 1.0], (FIELD_DIRECTIONS, 1)), field))
    magnitude = np.linalg.norm(mag[:, [CHANNEL_NAMES.index(n) for n in cal.magnetometer.channels]],
                               axis=1)
    return UnitErrors(
        seed=sim.truth.unit_id, misalignment_error=mis_err, misalignment_z=mis_z,
        scale_error_rel=scale_err, scale_z=scale_z, bias_error_lsb=bias_err, bias_z=bias_z,
        acc_bias_error_mg=1000 * bias_err["acc"] / acc_scale, rate_error_pct=rate_err,
        rate_pm_error_pct=rate_pm_err, rate_linear_error_pct=rate_linear_err,
        up_down_z=np.array([p.z for p in pairs if p.kind == "up-down-bias"]),
        field_spread_pct=float(100 * (magnitude.max() - magnitude.min()) / magnitude.mean()),
        flags=len(cal.flags))


def run_unit(seed: int) -> UnitErrors:
    sim = simulate_plan(make_unit(seed), seed)
    cal, pairs = fit_unit_with_pairs(sim.runs, records_for(sim.runs))
    return evaluate(sim, cal, pairs)


def summarise(results: list[UnitErrors]) -> dict:
    out: dict = {"units": len(results)}
    for sensor in ("gyro_440", "gyro_2000", "acc"):
        err = np.concatenate([r.misalignment_error[sensor] for r in results])
        z = np.concatenate([r.misalignment_z[sensor] for r in results])
        bz = np.concatenate([r.bias_z[sensor] for r in results])
        out[sensor] = {
            "misalignment_rms": float(np.sqrt(np.mean(err ** 2))),
            "misalignment_ci95_coverage": float(np.mean(np.abs(z) <= 1.96)),
            "scale_rms_rel": float(np.sqrt(np.mean(np.concatenate(
                [r.scale_error_rel[sensor] for r in results]) ** 2))),
            "scale_ci95_coverage": float(np.mean(np.abs(np.concatenate(
                [r.scale_z[sensor] for r in results])) <= 1.96)),
            "bias_rms_lsb": float(np.sqrt(np.mean(np.concatenate(
                [r.bias_error_lsb[sensor] for r in results]) ** 2))),
            "bias_ci95_coverage": float(np.mean(np.abs(bz) <= 1.96)),
        }
        if sensor != "acc":
            rate = np.array([r.rate_error_pct[sensor] for r in results])
            out[sensor]["rate_111_error_pct_rms"] = float(np.sqrt(np.mean(rate ** 2)))
            out[sensor]["rate_111_error_pct_max"] = float(rate.max())
            rate_pm = np.array([r.rate_pm_error_pct[sensor] for r in results])
            out[sensor]["rate_111_pm_error_pct_rms"] = float(np.sqrt(np.mean(rate_pm ** 2)))
            out[sensor]["rate_111_pm_error_pct_max"] = float(rate_pm.max())
            linear = np.array([r.rate_linear_error_pct[sensor] for r in results])
            out[sensor]["rate_111_linear_error_pct_rms"] = float(np.sqrt(np.mean(linear ** 2)))
            out[sensor]["rate_111_linear_error_pct_max"] = float(linear.max())
    acc_mg = np.concatenate([r.acc_bias_error_mg for r in results])
    up_down = np.concatenate([r.up_down_z for r in results])
    spread = np.array([r.field_spread_pct for r in results])
    out.update({
        "acc_bias_error_mg_rms": float(np.sqrt(np.mean(acc_mg ** 2))),
        "acc_bias_error_mg_max": float(np.abs(acc_mg).max()),
        "up_down_pairs": int(up_down.size),
        "up_down_within_3_sigma": float(np.mean(np.abs(up_down) <= 3)),
        "up_down_z_rms": float(np.sqrt(np.mean(up_down ** 2))),
        "field_spread_pct_median": float(np.median(spread)),
        "field_spread_pct_max": float(spread.max()),
        "units_flagged": int(sum(r.flags > 0 for r in results)),
    })
    return out


def monte_carlo(seeds) -> dict:
    return summarise([run_unit(seed) for seed in seeds])

"""imucal's Ferraris calibration and our unit model on one simulated recording.

The recording (one unit, agent.sim.wimu with every effect on, one SensorModel throughout): six
static positions (+-x, +-y, +-z up, STATIC_S each) and three rotations (+x, +y, +z up: at rest
REST_S, ramp at the controller's 1000 deg/s^2 to ROTATION_DPS, TURNS_DEG at that rate, ramp
down, at rest REST_S), REMOUNT_S between them.
- imucal (TurntableCalibration, expected_angle +TURNS_DEG plus the ramps' angle: our table
  turns counter-clockwise for a positive rate) gets the static samples and each rotation's
  whole record, for one gyro range at a time;
- ours (fit_unit with a plan of those nine items) gets the same samples as runs: each static
  position one step, each rotation three steps (rest, the constant rate after the settle
  time, rest).
Both are scored against the simulator's truth: scale (relative; tangent at zero for a gyro,
the secant through +-1 g for the accelerometer, whose reference is gravity) and misalignment
off-diagonals of the gyro triads and the accelerometer.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from imucal import FerrarisSignalRegions, TurntableCalibration

from agent.sim.wimu import SensorModel, UnitTruth, kinematics
from app.calibration.unit import fit_unit
from app.calibration.unit.triads import AXES
from app.contracts.channels import CHANNEL_NAMES, CHANNELS
from app.contracts.orientation import Mount
from app.contracts.plan import CalibrationPlan, PlanItem
from app.contracts.profiles import PROGRAM_ACCEL_DPS2, PROGRAM_SETTLE_S
from app.contracts.rundir import Channel, RunData, StepData
from app.contracts.unit_calibration import Triad
from app.contracts.units import STANDARD_GRAVITY_M_S2
from tests.app.calibration.unit_montecarlo import (
    DEVICE_MODEL,
    EPOCH,
    SAMPLE_RATE_HZ,
    make_unit,
    true_scales,
)

STATIC_S, REST_S, REMOUNT_S = 12.0, 5.0, 40.0
ROTATION_DPS, TURNS_DEG = 100.0, 720.0
SENSORS = {"acc": ("acc_x", "acc_y", "acc_z"),
           "gyro_440": ("gyro_x_440", "gyro_y_440", "gyro_z_440"),
           "gyro_2000": ("gyro_x_2000", "gyro_y_2000", "gyro_z_2000")}
PLAN = CalibrationPlan("ferraris-bench", DEVICE_MODEL, tuple(
    [PlanItem(f"static:{u}", f"{u} static", "static", str(Mount.parse(u)), ("static",), ())
     for u in ("+x", "-x", "+y", "-y", "+z", "-z")]
    + [PlanItem(f"rate:{u}", f"{u} rotation", "rate", str(Mount.parse(u)), ("rotation",), ())
       for u in ("+x", "+y", "+z")]), local_field_gauss=0.49)


def _profile(kind: str) -> tuple[np.ndarray, np.ndarray, list[tuple[float, float]]]:
    """(t, rate) of one segment from 0, and its step windows (start, end) for our runs."""
    dt = 1 / SAMPLE_RATE_HZ
    if kind == "static":
        t = np.arange(0, STATIC_S, dt)
        return t, np.zeros(t.size), [(PROGRAM_SETTLE_S, STATIC_S - 0.25)]
    ramp_s = ROTATION_DPS / PROGRAM_ACCEL_DPS2
    hold_s = TURNS_DEG / ROTATION_DPS
    total_s = 2 * REST_S + 2 * ramp_s + hold_s
    t = np.arange(0, total_s, dt)
    up = np.clip((t - REST_S) / ramp_s, 0, 1)
    down = np.clip((total_s - REST_S - t) / ramp_s, 0, 1)
    rate = ROTATION_DPS * np.minimum(up, down)
    windows = [(0.25, REST_S - 0.25),
               (REST_S + ramp_s + PROGRAM_SETTLE_S, REST_S + ramp_s + hold_s - 0.25),
               (total_s - REST_S + 0.25, total_s - 0.25)]
    return t, rate, windows


def record(truth: UnitTruth, seed: int
           ) -> tuple[list[RunData], dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Our runs, imucal's regions (raw codes, all 13 channels) and each region's mask of the
    samples imucal is given: all of a static position, the moving part of a rotation (as a
    user cuts it: ramp start to ramp end)."""
    model = SensorModel(truth, SAMPLE_RATE_HZ, seed=seed)
    now_s, runs, regions, rotating = 60.0, [], {}, {}
    segments = [("static", u) for u in ("+x", "-x", "+y", "-y", "+z", "-z")] + \
        [("rotation", u) for u in ("+x", "+y", "+z")]
    for n, (kind, up) in enumerate(segments):
        t, rate, windows = _profile(kind)
        angle = np.cumsum(rate) / SAMPLE_RATE_HZ
        mount = Mount.parse(up)
        omega, force, field = kinematics(mount, 0.0, 0.0, angle, rate, np.zeros(t.size))
        t_abs = now_s + t
        codes = model.sample(t_abs, omega, force, field,
                             truth.temperature_degC(t_abs)).astype(np.int64)
        axis = "xyz".index(mount.up_axis)
        name = (f"{'xyz'[axis]}_{'p' if mount.up_sign > 0 else 'a'}" if kind == "static"
                else f"{'xyz'[axis]}_rot")
        regions[name] = codes
        rotating[name] = rate > 0 if kind == "rotation" else np.ones(t.size, dtype=bool)
        steps = []
        for i, (lo, hi) in enumerate(windows):
            keep = (t >= lo) & (t <= hi)
            commanded = float(np.median(rate[keep]))
            steps.append(StepData(i, commanded, t[keep] - t[0], rate[keep], codes[keep]))
        header = {"format": "wimucal-run/1", "run_id": f"f{n}", "device_serial": truth.serial,
                  "device_model": DEVICE_MODEL, "unit_id": truth.unit_id,
                  "stimulus": "static" if kind == "static" else "rate", "profile": kind,
                  "orientation": str(mount), "aligned_axis": mount.up_axis,
                  "aligned_sign": mount.up_sign, "radius_m": None, "centripetal_sign": None,
                  "sample_rate_hz": SAMPLE_RATE_HZ,
                  "started_at": (EPOCH.fromtimestamp(EPOCH.timestamp() + t_abs[0], EPOCH.tzinfo)
                                 ).isoformat()}
        runs.append(RunData(Path(f"f{n}"), header, [Channel(*c) for c in CHANNELS], steps))
        now_s = t_abs[-1] + REMOUNT_S
    return runs, regions, rotating


def imucal_matrices(regions: dict[str, np.ndarray], rotating: dict[str, np.ndarray],
                    gyro: str) -> dict[str, np.ndarray]:
    """imucal's K R products (lsb per g, lsb per deg/s) for the accelerometer and one gyro."""
    acc_cols = [CHANNEL_NAMES.index(n) for n in SENSORS["acc"]]
    gyr_cols = [CHANNEL_NAMES.index(n) for n in SENSORS[gyro]]
    fields = {}
    for key, codes in regions.items():
        moving = rotating[key]
        fields[f"acc_{key}"] = codes[moving][:, acc_cols].astype(float)
        fields[f"gyr_{key}"] = codes[moving][:, gyr_cols].astype(float)
    ramp_deg = ROTATION_DPS ** 2 / PROGRAM_ACCEL_DPS2          # both ramps together
    calibration = TurntableCalibration(grav=STANDARD_GRAVITY_M_S2,
                                       expected_angle=TURNS_DEG + ramp_deg)
    info = calibration.compute(FerrarisSignalRegions(**fields), SAMPLE_RATE_HZ, "lsb", "lsb")
    return {"acc": info.K_a @ info.R_a * STANDARD_GRAVITY_M_S2, gyro: info.K_g @ info.R_g}


def errors(km: np.ndarray, truth: UnitTruth, sensor: str) -> tuple[np.ndarray, np.ndarray]:
    """(relative scale errors (3,), misalignment errors (6,)) of a K M product."""
    scale = np.diag(km)
    m = km / scale[:, None]
    true_scale = true_scales(truth, SENSORS[sensor])
    true_m = truth.acc_misalignment if sensor == "acc" else truth.gyro_misalignment
    return scale / true_scale - 1, (m - true_m)[~np.eye(3, dtype=bool)]


def stated_stderrs(triad: Triad) -> tuple[np.ndarray, np.ndarray]:
    """(relative scale stderrs (3,), misalignment stderrs (6,)) from the triad's covariance."""
    scale = np.array([triad.stderr(f"K_{a}") for a in AXES]) / np.array(
        triad.scale_lsb_per_unit)
    return scale, np.array([triad.stderr(f"M_{AXES[i]}{AXES[j]}") for i in range(3)
                            for j in range(3) if i != j])


def compare(seed: int) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Errors of imucal and of ours per sensor, and our stated standard errors ("stated"):
    the GLS posterior of the walking-bias model, the best variance any linear unbiased
    estimator reaches on these data when the model is the simulator's (white noise plus a
    bias random walk); the Monte Carlo checks it covers the errors."""
    truth = make_unit(seed)
    runs, regions, rotating = record(truth, seed)
    ours = fit_unit(runs, {}, PLAN)
    out: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {
        "imucal": {}, "wimucal": {}, "stated": {}}
    for gyro in ("gyro_440", "gyro_2000"):
        for sensor, km in imucal_matrices(regions, rotating, gyro).items():
            out["imucal"][sensor] = errors(km, truth, sensor)
    for triad in (*ours.gyro, ours.accelerometer):
        km = np.diag(triad.scale_lsb_per_unit) @ np.array(triad.misalignment)
        out["wimucal"][triad.sensor] = errors(km, truth, triad.sensor)
        out["stated"][triad.sensor] = stated_stderrs(triad)
    return out


def rms(values: list[np.ndarray]) -> float:
    return float(math.sqrt(np.mean(np.concatenate(values) ** 2)))

"""The paper's Table II units, end to end: simulated station on ptys -> capture -> run dir on
disk -> engine; then their azimuth validation (Table III) through the simulated program.

Each "Test n" of Table II is one gyro axis; here it is the z axis (4.5X output, gyro_z_440) of
its own simulated unit mounted +z. The units are given the paper's offset and sensitivity and
made linear on that output (no cubic: the paper reports only a line); the bias walk and the
temperature coefficient stay as the simulator draws them, with the temperature rising from
power-on. The packets carry glitches, which the engine screens.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from agent.capture import Capture, CaptureRequest
from agent.devices.base_station import TinyOsBaseStation
from agent.devices.microlynx import MicroLynx
from agent.sim.station import SimulatedStation
from agent.sim.wimu import UnitTruth
from app.calibration import azimuth_errors, calibrate_run
from app.calibration.datasheet import datasheet_conversion
from app.contracts.rundir import read_run_dir

CHANNEL = "gyro_z_440"
# Table II: (zero offset [lsb], sensitivity [lsb/(deg/s)]) of Tests 1..6
TABLE_II = [(2211.265489, 1.740461), (2378.852656, 3.702272), (2192.587658, 3.803676),
            (2169.163836, 3.668113), (2285.943634, 3.761703), (2243.469107, 1.799089)]
# Table III, datasheet column, at the 180, 360 and final 0 degree stops (its steps 2, 4, 6)
TABLE_III_DATASHEET_DEG = [(89, 174, 7), (689, 1581, 1894), (154, 259, -196), (-31, -165, -821),
                           (-104, -264, -918), (-119, -169, -477)]
# On a loaded 2-core machine the capture places the controller's events in WIMU time by
# the controller's own reported times (agent/capture_timing.py), not by when its status lines
# arrive, so scheduling delays no longer move a window (they once put the azimuth 0.4-18
# degrees off and rate-run offsets 3 standard errors off at x10 under load). Stops integrated
# 2-15 degrees off on a starved host were the simulator's, not the capture's: a move planned
# between the WIMU thread reading the plan and marking its samples' times started inside
# samples taken without it (agent/sim/motion.py, TableMotion.sample). Beside three busy loops
# this module failed 3 of 8 times before that fix and 0 of 8 after. Stops 120 degrees off in a
# clean-clone CI run were the capture's: the device clock dated status lines by a backlog of
# late WIMU bursts, and the program clock's offset fell seconds low (agent/capture_timing.py).
# x5: in a later clean-clone run on a starved host (pytest 968 s against 683-825 s) the
# base station's FIFO overflowed at x10, 1.6 s of samples were lost and no integral can
# survive that; at x5 the same stall of the agent loses half as much simulated time.
TIME_SCALE = 5.0
SAMPLE_RATE_HZ = 200.0
# The capture's watchdogs (wall seconds): the simulator shares this process's GIL with the
# capture, and the suite's other workers share the cores. The lab default of 1.5 s fired in a
# clean-clone run with four workers ("turntable controller silent"); silence itself is tested
# in tests/agent/test_capture.py.
DEVICE_TIMEOUT_S = 10.0
GLITCH_P = 0.002
PARALLEL_UNITS = 2


def table_ii_unit(test: int) -> UnitTruth:
    truth = UnitTruth.from_seed(900 + test, serial=f"TABLE2-TEST{test}")
    ch = truth.channels[CHANNEL]
    ch.offset_lsb, ch.sensitivity_lsb_per_unit = TABLE_II[test - 1]
    ch.cubic_lsb_per_unit3 = 0.0
    return truth


def capture(station: SimulatedStation, profile: str, run_dir):
    turntable = MicroLynx(station.turntable_path)  # default answer time-out: hosts get busy
    turntable.open()
    base_station = TinyOsBaseStation(station.base_station_path)
    try:
        result = Capture(turntable, base_station, CaptureRequest(profile, station.truth.serial),
                         run_dir, sample_rate_hz=SAMPLE_RATE_HZ,
                         status_timeout_s=DEVICE_TIMEOUT_S,
                         sample_timeout_s=DEVICE_TIMEOUT_S).run()
    finally:
        base_station.close()
        turntable.close()
    assert result.outcome == "completed", result.reason
    return read_run_dir(run_dir)


def unit_runs_for(test: int, base) -> tuple:
    truth = table_ii_unit(test)
    runs = []
    for profile in ("quick", "azimuth"):
        with SimulatedStation(truth, time_scale=TIME_SCALE, sample_rate_hz=SAMPLE_RATE_HZ,
                              noise_seed=test) as station:
            station.base_station.set_faults(glitch_p=GLITCH_P)
            runs.append(capture(station, profile, base / f"test{test}-{profile}"))
    return (test, truth, *runs)


@pytest.fixture(scope="module")
def all_unit_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("table2")
    with ThreadPoolExecutor(PARALLEL_UNITS) as pool:
        return {r[0]: r for r in pool.map(lambda t: unit_runs_for(t, base), range(1, 7))}


@pytest.fixture(params=range(1, 7), ids=lambda t: f"test{t}")
def unit_runs(request, all_unit_runs):
    return all_unit_runs[request.param]


def test_table_ii_values_are_recovered_within_their_stated_uncertainty(unit_runs):
    test, truth, rate_run, _ = unit_runs
    c = calibrate_run(rate_run, channels=[CHANNEL])[0]
    ch = truth.channels[CHANNEL]
    offset_lsb, sensitivity = TABLE_II[test - 1]
    # The zero offset is the run's mean code at rest: the nominal offset, the gyro's
    # g-sensitivity under 1 g on a level table, and the temperature term over the steps'
    # samples (the steps' t_s are the WIMU's clock, the simulator's temperature time). The
    # walk's own path is inside the station; from zero at power-on, its mean over the run
    # scatters about the nominal by q^2 (t0 + T / 3), added to the stated variance.
    used = [s.index for s in c.steps if s.used]
    t_s = np.concatenate([rate_run.steps[i].t_s for i in used])
    g_rate_dps = truth.gyro_g_sensitivity_dps_per_g[2] @ np.array([0.0, 0.0, 1.0])
    expected_offset_lsb = (offset_lsb + sensitivity * g_rate_dps + ch.temp_coeff_lsb_per_degC
                           * float(np.mean(truth.temperature_degC(t_s) - 25.0)))
    walk_var = ch.bias_walk_lsb_per_rts ** 2 * (t_s.min() + np.ptp(t_s) / 3)
    assert abs(c.zero_offset_lsb - expected_offset_lsb) <= 3 * np.sqrt(
        c.zero_offset_stderr ** 2 + walk_var)
    assert abs(c.sensitivity - sensitivity) <= 3 * c.sensitivity_stderr
    assert c.budget("sensitivity").expanded >= 2 * c.sensitivity_stderr


def test_azimuth_validation_calibrated_within_a_degree_datasheet_as_wrong_as_the_paper(unit_runs):
    test, truth, rate_run, azimuth_run = unit_runs
    c = calibrate_run(rate_run, channels=[CHANNEL])[0]
    stops = [s["stop_angle_deg"] for s in azimuth_run.header["steps"]]
    rows = azimuth_errors(azimuth_run.steps, stops, azimuth_run.channel_index(CHANNEL),
                          datasheet_conversion(CHANNEL), (c.zero_offset_lsb, c.sensitivity),
                          axis_sign=azimuth_run.header["aligned_sign"])
    assert [r["stop_angle_deg"] for r in rows] == [0.0, 180.0, 0.0, 360.0, 180.0, 0.0]
    # The bias drifts: the temperature term (known: the truth's tempco and temperature, the
    # rate run's mean taken out by its calibration) is predicted, the walk (inside the station,
    # from zero at each run's power-on) is allowed for: its integral over a time D from power-on
    # scatters by q sqrt(D^3 / 3), the rate run's mean by q sqrt(t0 + T / 3) times D.
    ch = truth.channels[CHANNEL]
    rate_t_s = np.concatenate([rate_run.steps[i].t_s for i, st in enumerate(c.steps) if st.used])
    rate_temp_degC = float(np.mean(truth.temperature_degC(rate_t_s)))
    ends_s = [s.t_s[-1] for s in azimuth_run.steps]

    def temp_lsb_s(end_s, reference_degC):
        grid_s = np.linspace(ends_s[0], end_s, 200)
        return ch.temp_coeff_lsb_per_degC * float(np.trapezoid(
            truth.temperature_degC(grid_s) - reference_degC, grid_s))

    def walk_allowance_deg(end_s, scale):
        q, span_s = ch.bias_walk_lsb_per_rts, end_s - ends_s[0]
        mean_sd = q * np.sqrt(rate_t_s.min() + np.ptp(rate_t_s) / 3)
        return 3 * np.hypot(q * np.sqrt(end_s ** 3 / 3), np.hypot(
            mean_sd, c.zero_offset_stderr) * span_s) / scale

    for row, end_s in zip(rows, ends_s, strict=True):
        predicted_error = temp_lsb_s(end_s, rate_temp_degC) / c.sensitivity
        assert abs(row["calibrated_error_deg"] - predicted_error) < 1.0 + walk_allowance_deg(
            end_s, c.sensitivity), rows
    # The datasheet conversion reads the angle scaled by S/S_ds plus its zero error integrated
    # over the time since the first stop. Table III's figures come from the paper's own timing
    # and mount (its signs do not follow its offsets), so the test checks our figures against
    # that prediction and their size against the paper's: tens to hundreds of degrees off.
    offset_lsb, sensitivity = TABLE_II[test - 1]
    ds_offset_lsb, ds_sensitivity = datasheet_conversion(CHANNEL)
    g_rate_dps = truth.gyro_g_sensitivity_dps_per_g[2] @ np.array([0.0, 0.0, 1.0])
    drift_dps = (offset_lsb + sensitivity * g_rate_dps - ds_offset_lsb) / ds_sensitivity
    for row, end_s in zip(rows, ends_s, strict=True):
        predicted = (row["stop_angle_deg"] * sensitivity / ds_sensitivity
                     + drift_dps * (end_s - ends_s[0]) + temp_lsb_s(end_s, 25.0) / ds_sensitivity)
        assert row["datasheet_deg"] == pytest.approx(
            predicted, abs=1.0 + walk_allowance_deg(end_s, ds_sensitivity))
    errors = [abs(rows[i]["datasheet_error_deg"]) for i in (1, 3, 5)]
    paper = [abs(a - stop)
             for a, stop in zip(TABLE_III_DATASHEET_DEG[test - 1], (180, 360, 0), strict=True)]
    if test == 1:  # offset within 1 lsb, sensitivity half: about half the angle, little drift
        assert errors[0] > 80 and errors[1] > 170 and errors[2] < 10 and paper[2] < 10
    else:
        # Test 3 at its 180 degree stop is the smallest: its drift nearly cancels its scale
        # error, 19.8 degrees at the program's exact timing (arrival-timed windows read it
        # later, and so a little larger).
        assert min(errors) > 15 and min(paper) > 20

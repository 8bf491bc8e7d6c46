"""The engine on whole runs: channels, roles, cross-axis, gain ratio, errors, apply, JSON."""
import json

import numpy as np
import pytest

from app.calibration import CalibrationError, ChannelCalibration, apply, calibrate_run
from app.calibration.datasheet import channel_axis_family
from tests.app.calibration.montecarlo import make_unit, simulate_run

ARCHITECTURE_FIELDS = {"channel", "unit", "zero_offset_lsb", "zero_offset_stderr", "sensitivity",
                       "sensitivity_stderr", "range_min", "range_max", "nonlinearity_pct_fs",
                       "asymmetry_pct", "chi2", "n_steps_used", "steps_excluded", "method",
                       "algorithm_version"}


@pytest.fixture(scope="module")
def unit_run():
    truth, _ = make_unit(7)
    run = simulate_run(truth, 7).run
    return truth, run


@pytest.fixture(scope="module")
def calibrations(unit_run):
    return {c.channel: c for c in calibrate_run(unit_run[1])}


def test_every_gyro_output_is_a_channel_and_the_rest_are_not_excited(calibrations):
    assert sorted(calibrations) == sorted(f"gyro_{a}_{r}" for a in "xyz" for r in ("440", "2000"))
    assert {c.role for n, c in calibrations.items() if "_z_" in n} == {"aligned"}
    assert {c.role for n, c in calibrations.items() if "_z_" not in n} == {"cross-axis"}


def test_recovers_the_aligned_outputs(unit_run, calibrations):
    truth, _ = unit_run
    for name in ("gyro_z_440", "gyro_z_2000"):
        c, t = calibrations[name], truth.channels[name]
        # the cubic biases the straight line a little: compare at the 0.5 % level here, the
        # Monte Carlo test does it at the Cramer-Rao bound
        assert c.sensitivity == pytest.approx(t.sensitivity_lsb_per_unit, rel=5e-3)
        assert c.zero_offset_lsb == pytest.approx(t.offset_lsb, abs=1.5)
        assert c.range_min < 0 < c.range_max


def test_cross_axis_is_the_misalignment(unit_run, calibrations):
    truth, _ = unit_run
    for axis, row in (("x", 0), ("y", 1)):
        c = calibrations[f"gyro_{axis}_440"]
        expected = (100 * truth.gyro_misalignment[row, 2]
                    * truth.channels[c.channel].sensitivity_lsb_per_unit
                    / truth.channels["gyro_z_440"].sensitivity_lsb_per_unit)
        assert c.cross_axis_pct.reference_channel == "gyro_z_440"
        assert c.cross_axis_pct.value == pytest.approx(expected, abs=0.05)


def test_gain_ratio_of_the_two_outputs(unit_run, calibrations):
    truth, _ = unit_run
    ratio = calibrations["gyro_z_440"].gain_ratio_440_2000
    expected = (truth.channels["gyro_z_440"].sensitivity_lsb_per_unit
                / truth.channels["gyro_z_2000"].sensitivity_lsb_per_unit)
    assert ratio.value == pytest.approx(expected, rel=5e-3)
    assert calibrations["gyro_x_440"].gain_ratio_440_2000 is None


def test_to_dict_is_the_documented_json(calibrations):
    d = json.loads(json.dumps(calibrations["gyro_z_440"].to_dict(), allow_nan=False))
    assert ARCHITECTURE_FIELDS <= d.keys()
    assert {"bias", "noise", "steps", "model", "nonlinearity_rms_pct_fs"} <= d.keys()
    assert d["model"]["direction"] == "raw -> physical"
    saturated = [e for e in d["steps_excluded"] if e["reason"] == "saturated"]
    assert saturated, "the sweep clips at the ADC rails"
    step = d["steps"][0]
    assert {"index", "stimulus", "mean_lsb", "std_lsb", "stderr_lsb", "n", "glitches",
            "residual_lsb", "used", "excluded_reason"} <= step.keys()
    assert sum(s["glitches"] for s in d["steps"]) > 0
    noise = d["noise"]
    # white noise only: N = sigma / sqrt(fs) in deg/s*sqrt(s); sigma includes the ADC's 0.5 lsb
    assert noise["random_walk_unit"] == "deg/s*sqrt(s)" and noise["random_walk"] > 0
    assert noise["bias_instability_tau_s"] > 0


def test_apply_is_the_inverse_of_the_line(calibrations):
    c = calibrations["gyro_z_440"]
    rate_dps = np.array([-100.0, 0.0, 250.0])
    codes = c.zero_offset_lsb + c.sensitivity * rate_dps
    np.testing.assert_allclose(apply(c, codes), rate_dps)


def test_the_record_round_trips_through_json(calibrations):
    for c in calibrations.values():
        text = json.dumps(c.to_dict(), allow_nan=False)
        assert ChannelCalibration.from_dict(json.loads(text)) == c


@pytest.mark.parametrize("kwargs, message", [
    ({"channels": ["mag_x"]}, "is a magnetometer"),
    ({"channels": ["nope"]}, "no channel 'nope'"),
    ({"method": "magic"}, "method 'magic'"),
])
def test_bad_requests(unit_run, kwargs, message):
    with pytest.raises(ValueError, match=message):
        calibrate_run(unit_run[1], **kwargs)


def test_too_few_usable_steps(unit_run):
    _, run = unit_run
    short = type(run)(run.path, run.header, run.channels, run.steps[:2])
    with pytest.raises(CalibrationError, match="too few usable steps"):
        calibrate_run(short, channels=["gyro_z_440"])


def test_upside_down_mount_keeps_the_sensor_axis_positive(unit_run, calibrations):
    _, run = unit_run
    flipped_steps = [type(s)(s.index, -s.commanded_rate_dps, s.t_s, -s.table_rate_dps, s.codes)
                     for s in run.steps]
    flipped = type(run)(run.path, {**run.header, "aligned_sign": -1}, run.channels, flipped_steps)
    c = calibrate_run(flipped, channels=["gyro_z_440"])[0]
    assert c.sensitivity == pytest.approx(calibrations["gyro_z_440"].sensitivity)


def test_centripetal_run_reports_the_radius_share():
    from app.contracts.rundir import Channel, RunData, StepData
    from app.contracts.units import STANDARD_GRAVITY_M_S2
    radius_m, sens = 0.1, 256.0
    rng = np.random.default_rng(0)
    steps = []
    for i, accel_g in enumerate(np.linspace(0, 2, 11)):
        rate_dps = np.rad2deg(np.sqrt(accel_g * STANDARD_GRAVITY_M_S2 / radius_m))
        codes = np.rint(5 + sens * accel_g + rng.normal(0, 2, (300, 1))).astype(np.int64)
        steps.append(StepData(i, rate_dps, np.arange(300) / 100, np.full(300, rate_dps), codes))
    run = RunData(None, {"stimulus": "centripetal", "radius_m": radius_m, "centripetal_sign": 1,
                         "sample_rate_hz": 100.0, "aligned_axis": "x"},
                  [Channel("acc_x", "accelerometer", "g")], steps)
    c = calibrate_run(run, radius_tolerance_m=0.0005)[0]
    assert c.sensitivity == pytest.approx(sens, rel=2e-3)
    assert c.radius.sensitivity_stderr_from_radius == pytest.approx(sens * 0.005, rel=2e-3)
    assert 0.9 < c.radius.radius_share_of_variance < 1.0  # 0.5 mm of 100 mm dominates


def test_channel_names():
    assert channel_axis_family("gyro_z_440") == ("z", "gyro_440")
    assert channel_axis_family("acc_y") == ("y", "acc")
    assert channel_axis_family("temp") == (None, "temp")

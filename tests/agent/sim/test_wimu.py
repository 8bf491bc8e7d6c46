"""The simulated unit: truth file, sensor transfer, noise, rails and table kinematics."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from agent.devices import wimu_packet
from agent.sim.wimu import (
    GYRO_440_LSB_PER_DPS,
    GYRO_2000_LSB_PER_DPS,
    GYRO_ZERO_RATE_LSB,
    SensorModel,
    UnitTruth,
    kinematics,
)
from app.contracts.channels import CHANNEL_NAMES
from app.contracts.orientation import Mount
from app.contracts.units import STANDARD_GRAVITY_M_S2

COL = {name: i for i, name in enumerate(CHANNEL_NAMES)}


def quiet(truth: UnitTruth) -> UnitTruth:
    """The same unit without noise, bias walk, cross-axis or g-sensitivity."""
    channels = {name: dataclasses.replace(ch, noise_density_per_rthz=0.0, adc_noise_lsb=0.0,
                                          bias_walk_lsb_per_rts=0.0)
                for name, ch in truth.channels.items()}
    return dataclasses.replace(truth, channels=channels, acc_misalignment=np.eye(3),
                               gyro_misalignment=np.eye(3), mag_misalignment=np.eye(3),
                               gyro_g_sensitivity_dps_per_g=np.zeros((3, 3)))


def stimuli(n, rate_dps=0.0, force_g=(0.0, 0.0, 1.0), field_gauss=(0.2, 0.0, -0.45), temp=25.0):
    return (np.tile(np.array([0.0, 0.0, rate_dps]), (n, 1)), np.tile(force_g, (n, 1)),
            np.tile(field_gauss, (n, 1)), np.full(n, temp))


def test_from_seed_is_reproducible_and_seeds_differ():
    assert UnitTruth.from_seed(5).to_dict() == UnitTruth.from_seed(5).to_dict()
    assert UnitTruth.from_seed(5).to_dict() != UnitTruth.from_seed(6).to_dict()
    assert UnitTruth.from_seed(5, serial="WIMU-042").serial == "WIMU-042"


def test_truth_file_round_trip(tmp_path):
    truth = UnitTruth.from_seed(11)
    path = tmp_path / "truth.json"
    truth.save(path)
    assert UnitTruth.from_json(path).to_dict() == truth.to_dict()
    assert UnitTruth.from_json(json.loads(path.read_text())).to_dict() == truth.to_dict()


def test_bad_truth_files_say_what_was_expected(tmp_path):
    data = UnitTruth.from_seed(1).to_dict()
    with pytest.raises(ValueError, match="wimucal-unit-truth/1"):
        UnitTruth.from_json({**data, "format": "other"})
    del data["channels"]["temp"]
    with pytest.raises(ValueError, match="expected exactly"):
        UnitTruth.from_json(data)
    data = UnitTruth.from_seed(1).to_dict()
    data["gyro_misalignment"] = [[1, 0], [0, 1]]
    with pytest.raises(ValueError, match="expected 3x3"):
        UnitTruth.from_json(data)


def test_seeded_spreads_look_like_table_ii():
    units = [UnitTruth.from_seed(s) for s in range(60)]
    offsets = np.array([u.channels[f"gyro_{a}_440"].offset_lsb for u in units for a in "xyz"])
    sens = np.array([u.channels[f"gyro_{a}_440"].sensitivity_lsb_per_unit
                     for u in units for a in "xyz"])
    assert 2030 < offsets.min() and offsets.max() < 2390
    assert 25 < offsets.std() < 80
    # Most near the datasheet's 3.719 lsb/(deg/s), some at about half, as Test 1 and 6.
    assert np.mean(np.abs(sens / GYRO_440_LSB_PER_DPS - 1) < 0.06) > 0.5
    assert np.any(np.abs(sens - 1.77) < 0.1)
    acc = np.array([u.channels["acc_x"].sensitivity_lsb_per_unit for u in units])
    assert 230 <= acc.min() and acc.max() <= 282


def test_noiseless_mean_is_offset_plus_linear_plus_cubic():
    truth = UnitTruth.from_seed(2)
    ch = truth.channels["gyro_x_440"]
    x = np.array([-300.0, -10.0, 0.0, 50.0, 300.0])
    expected = ch.offset_lsb + ch.sensitivity_lsb_per_unit * x + ch.cubic_lsb_per_unit3 * x**3
    assert np.allclose(truth.expected_code("gyro_x_440", x), expected)
    warm = truth.expected_code("gyro_x_440", 0.0, temp_degC=35.0)
    assert warm == pytest.approx(ch.offset_lsb + 10 * ch.temp_coeff_lsb_per_degC)


def test_sample_means_match_the_expected_code():
    truth = UnitTruth.from_seed(3)
    truth = dataclasses.replace(truth, channels={
        name: dataclasses.replace(ch, bias_walk_lsb_per_rts=0.0)
        for name, ch in truth.channels.items()})
    model = SensorModel(truth, 200.0, seed=1)
    n = 20000
    omega, force, field, temp = stimuli(n, rate_dps=120.0)
    codes = model.sample(np.arange(n) / 200.0, omega, force, field, temp)
    assert codes.dtype == np.int32 and codes.shape == (n, 13)
    mean = model.expected_codes(omega[:1], force[:1], field[:1], temp[:1])[0]
    # Rounding biases the mean of a code by at most exp(-2 pi^2 sigma^2) / pi lsb.
    rounding_lsb = np.exp(-2 * np.pi**2 * model.noise_lsb**2) / np.pi
    tolerance = 5 * model.noise_lsb / np.sqrt(n) + rounding_lsb
    assert np.all(np.abs(codes.mean(axis=0) - mean) < tolerance)
    assert np.allclose(codes.std(axis=0)[model.noise_lsb > 2], model.noise_lsb[model.noise_lsb > 2],
                       rtol=0.05)


def test_adxl345_noise_comes_from_its_noise_density():
    truth = UnitTruth.from_seed(4)
    model = SensorModel(truth, 200.0, seed=0)
    sens = truth.channels["acc_z"].sensitivity_lsb_per_unit
    # 430 ug/sqrt(Hz) over the 100 Hz bandwidth of a 200 Hz output data rate.
    assert model.noise_lsb[COL["acc_z"]] == pytest.approx(430e-6 * 10 * sens)


def test_codes_are_integers_of_the_quiet_transfer():
    truth = quiet(UnitTruth.from_seed(5))
    model = SensorModel(truth, 200.0, seed=0)
    omega, force, field, temp = stimuli(4, rate_dps=80.0)
    codes = model.sample(np.arange(4) / 200.0, omega, force, field, temp)
    assert codes[0, COL["gyro_z_440"]] == round(float(truth.expected_code("gyro_z_440", 80.0)))
    assert codes[0, COL["acc_z"]] == round(float(truth.expected_code("acc_z", 1.0)))
    assert np.all(codes == codes[0])


def test_gyro_outputs_saturate_at_the_adc_rails():
    truth = quiet(UnitTruth.from_seed(6))
    assert truth.expected_code("gyro_x_440", 5000.0) == 4095
    assert truth.expected_code("gyro_x_440", -5000.0) == 0


def test_plain_gyro_output_clips_asymmetrically():
    # 1.35 V of a 2.5 V ADC: the plain output has 2700 deg/s of room below zero but only
    # about 2300 deg/s above it.
    assert (4095 - GYRO_ZERO_RATE_LSB) / GYRO_2000_LSB_PER_DPS == pytest.approx(2299, abs=1)
    truth = quiet(UnitTruth.from_seed(0))
    ch = truth.channels["gyro_z_2000"]
    top_dps = (4095 - ch.offset_lsb) / ch.sensitivity_lsb_per_unit
    bottom_dps = ch.offset_lsb / ch.sensitivity_lsb_per_unit
    assert bottom_dps - top_dps > 200
    assert truth.expected_code("gyro_z_2000", 2500.0) == 4095
    assert 0 < truth.expected_code("gyro_z_2000", -2500.0) < 400


def test_accelerometer_saturates_at_its_10_bit_codes():
    truth = quiet(UnitTruth.from_seed(7))
    assert truth.expected_code("acc_x", 5.0) == 511
    assert truth.expected_code("acc_x", -5.0) == -512


def test_magnetometer_overflow_reads_minus_4096():
    truth = quiet(UnitTruth.from_seed(8))
    assert truth.expected_code("mag_y", 3.0) == -4096
    assert truth.expected_code("mag_y", -3.0) == -4096
    assert wimu_packet.range_reject_reasons(np.array([[0] * 9 + [0, -4096, 0, 1000]])) == [
        (0, "range:mag_y")]


def test_misalignment_and_g_sensitivity_couple_axes():
    truth = UnitTruth.from_seed(9)
    model = SensorModel(truth, 200.0, seed=0)
    base = model.channel_inputs(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)), 25.0)
    turning = model.channel_inputs(np.array([[0.0, 0.0, 100.0]]), np.zeros((1, 3)),
                                   np.zeros((1, 3)), 25.0)
    assert turning[0, COL["gyro_x_440"]] - base[0, COL["gyro_x_440"]] == pytest.approx(
        100.0 * truth.gyro_misalignment[0, 2])
    assert turning[0, COL["gyro_z_440"]] == pytest.approx(100.0)
    lifted = model.channel_inputs(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]),
                                  np.zeros((1, 3)), 25.0)
    assert lifted[0, COL["gyro_y_2000"]] == pytest.approx(
        truth.gyro_g_sensitivity_dps_per_g[1, 2])


def test_sampling_in_chunks_equals_one_call():
    truth = UnitTruth.from_seed(10)
    n = 400
    t = np.arange(n) / 200.0
    omega, force, field, temp = stimuli(n, rate_dps=30.0)
    whole = SensorModel(truth, 200.0, seed=3).sample(t, omega, force, field, temp)
    parts = SensorModel(truth, 200.0, seed=3)
    split = np.vstack([parts.sample(t[s], omega[s], force[s], field[s], temp[s])
                       for s in (slice(0, 150), slice(150, 151), slice(151, n))])
    assert np.array_equal(whole, split)


def test_bias_random_walk_grows_with_time():
    truth = quiet(UnitTruth.from_seed(12))
    walk_lsb_per_rts = 2.0
    truth = dataclasses.replace(truth, channels={
        **truth.channels,
        "gyro_x_440": dataclasses.replace(truth.channels["gyro_x_440"],
                                          bias_walk_lsb_per_rts=walk_lsb_per_rts)})
    ends = []
    for seed in range(200):
        model = SensorModel(truth, 10.0, seed=seed)
        t = np.arange(1001) / 10.0   # 100 s
        codes = model.sample(t, *stimuli(t.size))
        ends.append(codes[-1, COL["gyro_x_440"]] - codes[0, COL["gyro_x_440"]])
    # Var = q^2 t = 4 * 100: std 20 lsb, within the sampling error of 200 runs.
    assert np.std(ends) == pytest.approx(walk_lsb_per_rts * 10.0, rel=0.2)


def test_warm_up_temperature_curve():
    truth = UnitTruth.from_seed(13)
    temps = truth.temperature_degC(np.array([0.0, 1e6]))
    assert temps[0] == pytest.approx(truth.temp_start_degC)
    assert temps[1] == pytest.approx(truth.temp_start_degC + truth.temp_rise_degC)


def test_bad_stimuli_shapes_are_clear_errors():
    model = SensorModel(UnitTruth.from_seed(1), 200.0, seed=0)
    with pytest.raises(ValueError, match=r"expected \(n, 3\)"):
        model.sample(np.zeros(2), np.zeros((2, 2)), np.zeros((2, 3)), np.zeros((2, 3)),
                     np.zeros(2))
    with pytest.raises(ValueError, match="one each"):
        model.sample(np.zeros(3), *stimuli(2))


# --- kinematics ---------------------------------------------------------------------------

def one(mount, radius_m=0.0, tilt_deg=0.0, angle_deg=0.0, rate_dps=0.0, accel_dps2=0.0):
    omega, force, field = kinematics(Mount.parse(mount), radius_m, tilt_deg, [angle_deg],
                                     [rate_dps], [accel_dps2])
    return omega[0], force[0], field[0]


def test_flat_unit_reads_the_rate_on_z_and_plus_1_g():
    omega, force, _ = one("+z", rate_dps=100.0)
    assert np.allclose(omega, [0, 0, 100.0])
    assert np.allclose(force, [0, 0, 1.0])


def test_minus_x_up_reads_minus_rate_on_x():
    omega, force, _ = one("-x", rate_dps=100.0)
    assert np.allclose(omega, [-100.0, 0, 0])
    assert np.allclose(force, [-1.0, 0, 0])


def test_centripetal_points_to_the_centre():
    w_rad_s = np.deg2rad(360.0)
    _, force, _ = one("+z,+x", radius_m=0.1, rate_dps=360.0)
    assert force[0] == pytest.approx(w_rad_s**2 * 0.1 / STANDARD_GRAVITY_M_S2)
    _, force, _ = one("+z,-y", radius_m=0.1, rate_dps=-360.0)   # either turning direction
    assert force[1] == pytest.approx(-w_rad_s**2 * 0.1 / STANDARD_GRAVITY_M_S2)


def test_tangential_acceleration_opposes_table_y_for_a_ccw_speed_up():
    _, force, _ = one("+z,+x", radius_m=0.2, accel_dps2=500.0)
    # +x inward, +z up → unit y = table Y; the unit moves along -Y when turning CCW.
    assert force[1] == pytest.approx(-0.2 * np.deg2rad(500.0) / STANDARD_GRAVITY_M_S2)


def test_tilted_table_adds_gravity_that_rotates_with_the_angle():
    tilt = 2.0
    for angle, expected in ((0.0, (1, 0)), (90.0, (0, -1)), (180.0, (-1, 0))):
        _, force, _ = one("+z,+x", tilt_deg=tilt, angle_deg=angle)
        assert force[:2] == pytest.approx(np.sin(np.deg2rad(tilt)) * np.array(expected),
                                          abs=1e-12)
        assert force[2] == pytest.approx(np.cos(np.deg2rad(tilt)))


def test_earth_field_turns_with_the_table():
    _, _, field0 = one("+z,+x", angle_deg=0.0)
    _, _, field90 = one("+z,+x", angle_deg=90.0)
    assert np.linalg.norm(field0) == pytest.approx(0.49)
    assert field0[2] < 0                     # inclination: the field dips down
    assert field90[:2] == pytest.approx([0.0, -field0[0]], abs=1e-12)


def test_kinematics_refuses_mismatched_arrays():
    with pytest.raises(ValueError, match=r"expected three \(n,\) arrays"):
        kinematics(Mount.parse("+z"), 0.0, 0.0, [0.0, 1.0], [0.0], [0.0])

"""fit_unit's refusals and QA flags, and apply_unit on one simulated unit."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from app.calibration.unit import IncompleteUnit, UnitFitError, apply_unit, fit_unit
from app.contracts.channels import CHANNEL_NAMES
from tests.app.calibration.unit_montecarlo import _noiseless


def _relabelled(run, **header):
    return dataclasses.replace(run, header={**run.header, **header})


def _find(runs, profile, up):
    return next(i for i, r in enumerate(runs)
                if r.header["profile"] == profile and r.header["orientation"].startswith(up))


def test_a_missing_mounting_is_named_never_a_partial_model(plan_sim, plan_records):
    runs = list(plan_sim.runs)
    i = _find(runs, "unitrate", "+y")
    runs[i] = _relabelled(runs[i], profile="gyrfine")   # covers the 440 range only
    with pytest.raises(IncompleteUnit) as raised:
        fit_unit(runs, plan_records)
    assert str(raised.value) == "incomplete: needs +y up on the 2000 range"
    assert [item.key for item in raised.value.missing] == ["rate:+y:2000"]


def test_every_missing_item_is_listed(plan_sim, plan_records):
    runs = [r for r in plan_sim.runs if r.header["stimulus"] != "static"]
    with pytest.raises(IncompleteUnit) as raised:
        fit_unit(runs, plan_records)
    assert len(raised.value.missing) == 9  # six positions, and +x +y +z again
    assert "+x up at rest (static position)" in str(raised.value)


def test_a_position_seen_once_leaves_its_repeat_missing(plan_sim, plan_records):
    """The second +z static run is a run of its own: the first never stands in for it."""
    runs = list(plan_sim.runs)
    again = [i for i, r in enumerate(runs) if r.header["stimulus"] == "static"
             and r.header["orientation"].startswith("+z")][1]
    with pytest.raises(IncompleteUnit) as raised:
        fit_unit(runs[:again] + runs[again + 1:], plan_records)
    assert [i.key for i in raised.value.missing] == ["static:+z:again"]


@pytest.mark.parametrize(("field", "value", "what"), [
    ("device_serial", "SIM999999", "serial"), ("device_model", "other-imu", "device model"),
    ("unit_id", 4242, "unit id")])
def test_runs_of_different_units_are_refused_with_the_reason(plan_sim, plan_records, field,
                                                             value, what):
    runs = list(plan_sim.runs)
    runs[5] = _relabelled(runs[5], **{field: value})
    with pytest.raises(UnitFitError, match=f"runs of different units: run r00 has {what} .*"
                                           f"run r05 has {value!r}"):
        fit_unit(runs, plan_records)


def test_a_device_model_without_a_plan_is_refused(plan_sim, plan_records):
    runs = [_relabelled(r, device_model="other-imu") for r in plan_sim.runs]
    with pytest.raises(UnitFitError, match="device model 'other-imu' has no calibration plan"):
        fit_unit(runs, plan_records)


def test_a_consistent_unit_has_no_flags(unit_fit):
    calibration, pairs = unit_fit
    assert calibration.flags == ()
    assert max(abs(p.z) for p in pairs) < 4


def test_two_runs_claiming_one_mounting_but_disagreeing_are_flagged(plan_sim, plan_records):
    runs = list(plan_sim.runs)
    down = runs[_find(runs, "unitrate", "-z")]
    # The operator recorded +z but the unit was upside down: a second "+z" run.
    runs.append(_relabelled(down, orientation="+z,+x", aligned_sign=1, run_id="mislabelled"))
    records = dict(plan_records)
    records["mislabelled"] = records[down.header["run_id"]]
    calibration = fit_unit(runs, records)
    mounting = [f for f in calibration.flags if f.kind == "same-mounting"
                and "mislabelled" in f.runs]
    assert mounting, calibration.flags
    assert abs(mounting[0].z) > 100
    assert "claim the same mounting" in mounting[0].message


def test_apply_recovers_a_known_rotation_and_field(plan_sim, unit_fit):
    calibration, _ = unit_fit
    omega = np.array([[120.0, -80.0, 40.0]])
    force = np.array([[0.0, 0.6, 0.8]])
    field = np.array([[0.2, 0.1, -0.42]])
    values = apply_unit(calibration, _noiseless(plan_sim, omega, force, field))[0]
    col = {n: i for i, n in enumerate(CHANNEL_NAMES)}
    acc = values[[col["acc_x"], col["acc_y"], col["acc_z"]]]
    assert np.allclose(acc, force[0], atol=2e-3)
    # Within the bias's walk-limited uncertainty at the plan's end: ~0.05 and ~0.1 deg/s.
    for r, atol_dps in (("440", 0.2), ("2000", 0.4)):
        rate = values[[col[f"gyro_{a}_{r}"] for a in "xyz"]]
        assert np.allclose(rate, omega[0], rtol=0, atol=atol_dps), r
    mag = values[[col["mag_x"], col["mag_y"], col["mag_z"]]]
    assert math.isclose(np.linalg.norm(mag), np.linalg.norm(field), rel_tol=3e-3)


def test_apply_gives_nan_for_a_saturated_triad_only(unit_fit):
    calibration, _ = unit_fit
    codes = np.tile(np.array([0, 0, 256, 2212, 2212, 2212, 2212, 2212, 2212, 100, 0, -500,
                              1229]), (3, 1))
    codes[1, CHANNEL_NAMES.index("gyro_x_440")] = 4095      # on the rail
    codes[2, CHANNEL_NAMES.index("mag_y")] = -4096          # the HMC5843's overflow code
    values = apply_unit(calibration, codes)
    gyro_440 = [CHANNEL_NAMES.index(f"gyro_{a}_440") for a in "xyz"]
    mag = [CHANNEL_NAMES.index(f"mag_{a}") for a in "xyz"]
    assert np.all(np.isfinite(values[0]))
    assert np.all(np.isnan(values[1, gyro_440])) and np.all(np.isfinite(np.delete(values[1],
                                                                                  gyro_440)))
    assert np.all(np.isnan(values[2, mag])) and np.all(np.isfinite(np.delete(values[2], mag)))
    assert values[0, CHANNEL_NAMES.index("temp")] == pytest.approx((1229 - 819.2) / 16.384)


def test_apply_refuses_codes_of_the_wrong_shape(unit_fit):
    with pytest.raises(ValueError, match="13 channel names"):
        apply_unit(unit_fit[0], np.zeros((2, 12)))

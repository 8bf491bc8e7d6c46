"""The imucal export loads with imucal's own loader, and imucal's calibrate() agrees with ours."""
from __future__ import annotations

import json

import numpy as np
import pytest
from imucal import TurntableCalibrationInfo
from imucal.management import load_calibration_info

from app.calibration.unit import apply_unit, imucal_calibration_info
from app.contracts.channels import CHANNEL_NAMES
from app.contracts.units import STANDARD_GRAVITY_M_S2


@pytest.mark.parametrize("gyro_range", ["440", "2000"])
def test_imucal_calibrate_on_raw_codes_agrees_with_apply_unit(tmp_path, plan_sim, unit_fit,
                                                             gyro_range):
    calibration, _ = unit_fit
    path = tmp_path / "imucal.json"
    path.write_text(json.dumps(imucal_calibration_info(calibration, gyro_range)))
    info = load_calibration_info(path)
    assert isinstance(info, TurntableCalibrationInfo)
    codes = np.concatenate([s.codes for s in plan_sim.runs[1].steps])   # a rate run's samples
    acc_cols = [CHANNEL_NAMES.index(f"acc_{a}") for a in "xyz"]
    gyr_cols = [CHANNEL_NAMES.index(f"gyro_{a}_{gyro_range}") for a in "xyz"]
    ours = apply_unit(calibration, codes)
    keep = np.all(np.isfinite(ours[:, acc_cols + gyr_cols]), axis=1)
    acc, gyr = info.calibrate(codes[keep][:, acc_cols].astype(float),
                              codes[keep][:, gyr_cols].astype(float), "lsb", "lsb")
    assert keep.sum() > 1000
    assert np.max(np.abs(acc / STANDARD_GRAVITY_M_S2 - ours[keep][:, acc_cols])) < 1e-9
    assert np.max(np.abs(gyr - ours[keep][:, gyr_cols])) < 1e-9


def test_an_unknown_gyro_range_is_refused(unit_fit):
    with pytest.raises(ValueError, match="expected one of 440, 2000"):
        imucal_calibration_info(unit_fit[0], "500")

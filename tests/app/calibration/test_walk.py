"""The drift fit (app/calibration/walk.py, drift.py) and the GUM budget (budget.py)."""
from __future__ import annotations

import numpy as np
import pytest

from app.calibration.budget import STATION_DEFAULTS, channel_budgets, station_settings
from app.calibration.drift import temperature_degC
from app.calibration.fit import wls_line
from app.calibration.unit.walk import walk_gls
from app.calibration.walk import STILL_LSB_PER_RTS, drift_line
from app.contracts.calibration import Estimate

RATES_DPS = np.array([0.0, 0.0, 100.0, -100.0, 0.0, -200.0, 200.0, 0.0, 300.0, -300.0, 0.0, 0.0])


def _steps(rng, walk_lsb_per_rts=0.0, tempco=0.0, temps_degC=None, sensitivity=3.7):
    t_s = np.arange(RATES_DPS.size) * 4.0
    var = np.full(t_s.size, 0.01)
    walk = np.cumsum(rng.normal(0.0, walk_lsb_per_rts * 2.0, t_s.size))
    temps = np.full(t_s.size, 25.0) if temps_degC is None else temps_degC
    y = (2200.0 + sensitivity * RATES_DPS + walk + tempco * (temps - 25.0)
         + rng.normal(0.0, 0.1, t_s.size))
    return t_s, np.full(t_s.size, 3.0), y, var, temps


def test_a_still_bias_is_the_weighted_line_with_the_walk_it_cannot_rule_out_stated():
    t_s, dur_s, y, var, _ = _steps(np.random.default_rng(1))
    fit = drift_line(t_s, dur_s, RATES_DPS, y, var)
    line = wls_line(RATES_DPS, y, np.sqrt(var))
    assert fit.walk_lsb_per_rts == STILL_LSB_PER_RTS and not fit.poor_fit
    assert fit.sensitivity == pytest.approx(line.sensitivity, rel=1e-6)
    # the stated error allows for a walk up to REML's upper limit: never below the white one
    assert line.sensitivity_stderr <= fit.estimates()[1].stderr < 3 * line.sensitivity_stderr


def test_with_a_walk_the_line_is_the_unit_models_gls():
    t_s, dur_s, y, var, _ = _steps(np.random.default_rng(2), walk_lsb_per_rts=0.2)
    fit = drift_line(t_s, dur_s, RATES_DPS, y, var)
    assert fit.walk_lsb_per_rts > 0.05
    banded = walk_gls(t_s, y, var, dur_s, RATES_DPS[:, None], q=fit.walk_lsb_per_rts)
    assert fit.sensitivity == pytest.approx(banded.beta[0], rel=1e-9)
    assert fit.estimates()[1].stderr == pytest.approx(np.sqrt(banded.covariance[0, 0]), rel=1e-6)
    # the walk's bias is followed at the zero steps
    zero = RATES_DPS == 0
    assert np.abs(fit.bias_lsb[zero] - y[zero]).max() < 0.3


def test_the_temperature_coefficient_and_the_bias_at_25_degc():
    temps = np.linspace(22.0, 26.0, RATES_DPS.size)
    t_s, dur_s, y, var, temps = _steps(np.random.default_rng(3), tempco=0.5, temps_degC=temps)
    fit = drift_line(t_s, dur_s, RATES_DPS, y, var, temps)
    value, stderr = fit.tempco_lsb_per_degC
    assert abs(value - 0.5) <= 3 * stderr
    offset_25c, stderr_25c = fit.offset_25c_lsb
    assert abs(offset_25c - 2200.0) <= 3 * stderr_25c
    # the run-mean offset carries the mean temperature term
    assert fit.offset_lsb == pytest.approx(offset_25c + value * (temps.mean() - 25.0), abs=1e-6)


def test_no_temperature_term_without_a_span():
    t_s, dur_s, y, var, temps = _steps(np.random.default_rng(4))
    assert drift_line(t_s, dur_s, RATES_DPS, y, var, temps).tempco_lsb_per_degC is None


def test_the_temperature_channel_by_its_datasheet_line():
    assert temperature_degC(np.array([819.2, 819.2 + 16.384 * 25])) == pytest.approx([0.0, 25.0])


def test_budgets_rate_and_centripetal():
    s, o = Estimate(3.7, 1e-4), Estimate(2200.0, 0.01)
    sens, off = channel_budgets("rate", s, o, "deg/s", STATION_DEFAULTS, None)
    assert [c.source for c in sens.components] == ["fit (Type A)", "table rate accuracy",
                                                   "mounting alignment"]
    assert sens.expanded == pytest.approx(2 * sens.combined_standard)
    assert sens.combined_standard > s.stderr and off.combined_standard == o.stderr
    sens, off = channel_budgets("centripetal", Estimate(256.0, 0.01), o, "g",
                                STATION_DEFAULTS, 0.1)
    radius = next(c for c in sens.components if c.source == "centripetal radius")
    assert radius.standard_uncertainty == pytest.approx(256.0 * 0.5e-3 / 0.1)
    assert len(off.components) == 2


def test_station_settings_from_run_json_and_refused_when_not_numbers():
    assert station_settings({"rate_accuracy_ppm": 10})["rate_accuracy_ppm"] == 10.0
    assert station_settings({}, radius_tolerance_m=1e-3)["radius_tolerance_m"] == 1e-3
    with pytest.raises(ValueError, match="alignment_deg"):
        station_settings({"alignment_deg": -1})

"""Step statistics, glitch screening, saturation, the WLS line and its figures, on small tables."""
import numpy as np
import pytest

from app.calibration.fit import wls_line
from app.calibration.metrics import asymmetry_pct, nonlinearity_pct_fs, radius_share, ratio
from app.calibration.step_stats import glitch_mask, rounding_error_lsb, step_statistics
from app.calibration.stimulus import centripetal_g, dwell_rate_dps
from app.contracts.calibration import Estimate


def noisy(mean, sigma, n=400, seed=0):
    return np.rint(np.random.default_rng(seed).normal(mean, sigma, n)).astype(np.int64)


@pytest.mark.parametrize("glitch_codes, expected", [
    ([], 0), ([4095], 1), ([0, 4000, 2500], 3), ([2004], 0),  # 2004: within 8 robust sigmas
])
def test_glitches_are_counted_and_left_out(glitch_codes, expected):
    codes = noisy(2000.0, 1.0)
    codes[:len(glitch_codes)] = glitch_codes
    assert glitch_mask(codes).sum() == expected
    stats = step_statistics([codes, noisy(2100.0, 1.0, seed=1)])[0]
    assert stats.glitches == expected and stats.n == codes.size - expected
    assert stats.mean_lsb == pytest.approx(2000.0, abs=0.2)


def test_quiet_output_is_not_screened_as_glitches():
    codes = np.full(300, 2211)
    codes[::7] = 2212
    assert not glitch_mask(codes).any()


@pytest.mark.parametrize("means, sigma, saturated", [
    # two steps pinned on the ADC rail 4095 (the second partly): both saturated
    ([2000, 3000, 4094.5, 4400], 1.0, [False, False, True, True]),
    # one step alone at the top code of a quiet output is not a rail
    ([2000, 2100, 2200], 0.2, [False, False, False]),
    # a stuck output (spread collapsed) in a noisy channel
    ([2000, 2100, 2200], None, [False, False, True]),
    # a quiet cross-axis output that never travels 64 codes: never pinned
    ([2000.2, 2000.4, 2000.6, 2000.8], 0.3, [False, False, False, False]),
])
def test_saturation(means, sigma, saturated):
    steps = [np.clip(noisy(m, sigma if sigma else 3.0, seed=i), 0, 4095)
             for i, m in enumerate(means)]
    if sigma is None:
        steps[-1] = np.full(400, 2200)
    assert [s.saturated for s in step_statistics(steps)] == saturated


# std 0.5: sigma^2 = 0.25 - 1/12, exp(-4 pi^2 sigma^2) / (2 pi^2) = 7.0e-5, sqrt = 0.0084
@pytest.mark.parametrize("std_lsb, expected",
                         [(0.0, 12 ** -0.5), (0.28, 12 ** -0.5), (0.5, 0.0084), (1.0, 0.0)])
def test_rounding_error_of_a_mean(std_lsb, expected):
    assert rounding_error_lsb(std_lsb) == pytest.approx(expected, abs=1e-3)


def test_standard_error_is_std_over_root_n_for_dithered_noise():
    codes = noisy(1000.0, 2.0, n=900)
    stats = step_statistics([codes, noisy(1500.0, 2.0, n=900, seed=3)])[0]
    assert stats.stderr_lsb == pytest.approx(codes.std(ddof=1) / 30, rel=1e-6)


def test_wls_line_recovers_an_exact_line_and_its_covariance():
    x = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    sigma = np.array([0.1, 0.2, 0.1, 0.2, 0.1])
    fit = wls_line(x, 5.0 + 3.0 * x, sigma)
    assert (fit.offset_lsb, fit.sensitivity, fit.chi2, fit.dof) == pytest.approx((5.0, 3.0, 0.0, 3))
    design = np.column_stack([np.ones_like(x), x])
    expected = np.linalg.inv(design.T @ np.diag(sigma ** -2) @ design)
    np.testing.assert_allclose(fit.covariance, expected)


def test_wls_line_needs_two_stimuli():
    with pytest.raises(ValueError):
        wls_line(np.array([1.0, 1.0]), np.array([2.0, 3.0]), np.array([1.0, 1.0]))


def test_nonlinearity_is_percent_of_full_scale_span():
    assert nonlinearity_pct_fs(np.array([0.5, -1.0, 0.5]), 2.0, -50.0, 50.0) == pytest.approx(
        (0.5, 100 * np.sqrt(0.5) / 200))


@pytest.mark.parametrize("plus, minus, expected", [(2.0, 2.0, 0.0), (2.2, 1.8, 20.0)])
def test_asymmetry_fits_each_sign(plus, minus, expected):
    x = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    y = 10 + np.where(x > 0, plus, minus) * x
    assert asymmetry_pct(x, y, np.full(5, 0.01)).value == pytest.approx(expected)


def test_ratio_and_radius_share():
    r = ratio(Estimate(4.0, 0.04), Estimate(2.0, 0.0))
    assert (r.value, r.stderr) == pytest.approx((2.0, 0.02))
    share = radius_share(Estimate(256.0, 0.1), radius_m=0.1, radius_tolerance_m=0.0001)
    assert share.sensitivity_stderr_from_radius == pytest.approx(0.256)
    assert share.radius_share_of_variance == pytest.approx(0.256 ** 2 / (0.256 ** 2 + 0.01))


@pytest.mark.parametrize("reported, commanded, expected", [
    ([299.96, 300.01, 302.2, 300.05], 300.0, (300.0, "commanded")),   # ripple, a held transient
    ([298.9, 299.0, 299.1], 300.0, (299.0, "reported")),              # the table ran 0.3 % slow
    ([], 100.0, (100.0, "commanded")),
])
def test_dwell_rate(reported, commanded, expected):
    assert dwell_rate_dps(np.array(reported), commanded) == expected


def test_centripetal_stimulus():
    # 1 rev/s at 0.2 m: w^2 r = 7.896 m/s^2 = 0.8052 g; the sign says which way the axis points
    assert centripetal_g(360.0, 0.2, -1) == pytest.approx(-(2 * np.pi) ** 2 * 0.2 / 9.80665)

"""Monte Carlo of the engine against simulated truth (shared by the test and bench/).

Each unit is agent.sim.wimu.UnitTruth.from_seed(seed) sampled through SensorModel at known table
rates (no ptys), on the aligned gyro_z_440 output: realistic white noise drawn per unit,
quantisation to integer codes, clipping at the ADC's 0 and 4095 on both ends of a +-700 deg/s
sweep, glitch samples, and the unit's own cubic nonlinearity. Bias walk and temperature drift
are switched off: they are not white step noise, so no per-step estimator can reach the
white-noise Cramer-Rao bound with them (docs/calibration.md, "What truth means").

Truth, per unit, computed exactly from the parameters (not from samples):
- the expected code of every step and its per-sample variance, summing the rounded, clipped
  Gaussian over codes;
- the true linear range: the robust rule run on those noise-free means with the true
  standard errors;
- the true offset and sensitivity: the engine's WLS line (its range, its weights) through
  the noise-free means, i.e. the IEEE definition applied to the true response over the
  stated range; the Cramer-Rao bound is the WLS covariance over that range with the true
  sigmas. The same figures against the line over the *true* range, and against the
  model's own tangent b and S, are reported beside them: they add the cubic's bias.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agent.sim.wimu import SensorModel, UnitTruth, kinematics
from app.calibration import calibrate_run
from app.calibration.fit import wls_line
from app.calibration.linear_range import robust_linear_range
from app.calibration.step_stats import PINNED_FRACTION
from app.contracts.channels import CHANNELS
from app.contracts.orientation import Mount
from app.contracts.rundir import Channel, RunData, StepData

CHANNEL = "gyro_z_440"
COLUMN = [c[0] for c in CHANNELS].index(CHANNEL)
SAMPLE_RATE_HZ = 200.0
SAMPLES_PER_STEP = 600
RATES_DPS = np.array([0.0, *np.arange(-700.0, 701.0, 25.0)[np.arange(-700, 701, 25) != 0], 0.0])
GLITCH_P = 1e-3
RAIL_MAX_CODE = 4095


@dataclass
class UnitResult:
    seed: int
    method: str
    offset_error_lsb: float
    sensitivity_error: float
    offset_stderr: float
    sensitivity_stderr: float
    offset_crb: float              # variance
    sensitivity_crb: float
    offset_error_true_range_lsb: float   # against the line over the true range
    sensitivity_error_true_range: float
    offset_crb_true_range: float
    sensitivity_crb_true_range: float
    offset_error_tangent_lsb: float      # against the model's own b and S (cubic bias included)
    sensitivity_error_tangent: float
    low_end_steps: int             # how many steps the range's ends are off the true ones
    high_end_steps: int


def make_unit(seed: int) -> tuple[UnitTruth, float]:
    """The unit and its white noise sigma [lsb] on CHANNEL (between about 0.6 and 2 lsb)."""
    truth = UnitTruth.from_seed(seed)
    rng = np.random.default_rng([seed, 1])
    ch = truth.channels[CHANNEL]
    sigma_lsb = rng.uniform(0.6, 2.0)
    ch.noise_density_per_rthz = sigma_lsb / (abs(ch.sensitivity_lsb_per_unit)
                                             * math.sqrt(SAMPLE_RATE_HZ / 2))
    ch.bias_walk_lsb_per_rts = 0.0
    ch.temp_coeff_lsb_per_degC = 0.0
    return truth, float(SensorModel(truth, SAMPLE_RATE_HZ, seed=0).noise_lsb[COLUMN])


def simulate_run(truth: UnitTruth, seed: int) -> tuple[RunData, np.ndarray]:
    """A rate run at RATES_DPS; also returns the true input of CHANNEL at each step."""
    model = SensorModel(truth, SAMPLE_RATE_HZ, seed=seed)
    glitch_rng = np.random.default_rng([seed, 2])
    n, count = SAMPLES_PER_STEP, RATES_DPS.size
    # Steps one second apart (the ramp), all sampled in one call: one sample() per run is fast.
    t_s = (np.arange(count)[:, None] * (n / SAMPLE_RATE_HZ + 1.0)
           + np.arange(n)[None, :] / SAMPLE_RATE_HZ).ravel()
    rate_dps = np.repeat(RATES_DPS, n)
    omega, force, field = kinematics(Mount.parse("+z"), 0.0, 0.0, np.zeros(t_s.size), rate_dps,
                                     np.zeros(t_s.size))
    codes = model.sample(t_s, omega, force, field, np.full(t_s.size, 25.0)).astype(np.int64)
    hit = glitch_rng.random(t_s.size) < GLITCH_P
    codes[hit, COLUMN] = glitch_rng.integers(0, RAIL_MAX_CODE + 1, hit.sum())
    inputs = model.channel_inputs(omega[::n], force[::n], field[::n], np.full(count, 25.0))
    steps = [StepData(i, float(RATES_DPS[i]), t_s[i * n:(i + 1) * n], rate_dps[i * n:(i + 1) * n],
                      codes[i * n:(i + 1) * n]) for i in range(count)]
    header = {"stimulus": "rate", "sample_rate_hz": SAMPLE_RATE_HZ, "aligned_axis": "z",
              "aligned_sign": 1, "radius_m": None, "centripetal_sign": None,
              "device_serial": truth.serial}
    run = RunData(Path("montecarlo"), header, [Channel(*c) for c in CHANNELS], steps)
    return run, inputs[:, COLUMN]


def _normal_cdf(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1 + np.vectorize(math.erf)(z / math.sqrt(2)))


def quantised_moments(mu_lsb: float, sigma_lsb: float) -> tuple[float, float, float]:
    """(mean, variance, P(at a rail)) of clip(round(mu + sigma Z), 0, RAIL_MAX_CODE)."""
    lo = max(0, int(math.floor(mu_lsb - 9 * sigma_lsb)) - 1)
    hi = min(RAIL_MAX_CODE, int(math.ceil(mu_lsb + 9 * sigma_lsb)) + 1)
    if lo >= RAIL_MAX_CODE or hi <= 0:
        rail = 0 if hi <= 0 else RAIL_MAX_CODE
        return float(rail), 0.0, 1.0
    codes = np.arange(lo, hi + 1, dtype=np.float64)
    upper = np.where(codes == RAIL_MAX_CODE, 1.0, _normal_cdf((codes + 0.5 - mu_lsb) / sigma_lsb))
    lower = np.where(codes == 0, 0.0, _normal_cdf((codes - 0.5 - mu_lsb) / sigma_lsb))
    p = upper - lower
    mean = float((p * codes).sum())
    variance = float((p * (codes - mean) ** 2).sum())
    rail_p = float(p[codes == 0].sum() + p[codes == RAIL_MAX_CODE].sum())
    return mean, variance, rail_p


def unit_truth_line(truth: UnitTruth, sigma_lsb: float, inputs: np.ndarray):
    """(true range mask, true fit, noise-free means, true sigmas) of CHANNEL."""
    ch = truth.channels[CHANNEL]
    mu = ch.offset_lsb + ch.sensitivity_lsb_per_unit * inputs + ch.cubic_lsb_per_unit3 * inputs ** 3
    moments = [quantised_moments(m, sigma_lsb) for m in mu]
    mean = np.array([m[0] for m in moments])
    sigma = np.sqrt(np.array([m[1] for m in moments]) / SAMPLES_PER_STEP)
    saturated = np.array([m[2] >= PINNED_FRACTION for m in moments])
    usable = sigma > 0
    true_range = robust_linear_range(RATES_DPS, mean, np.where(usable, sigma, 1.0), saturated,
                                     usable & ~saturated).in_range
    fit = wls_line(RATES_DPS[true_range], mean[true_range], sigma[true_range])
    return true_range, fit, mean, sigma


def _end_offsets(used: np.ndarray, true_range: np.ndarray) -> tuple[int, int]:
    """Steps between the estimated and the true range ends, in sweep order."""
    order = np.argsort(RATES_DPS, kind="stable")
    rank = {x: i for i, x in enumerate(np.unique(RATES_DPS[order]))}
    ends = [(rank[RATES_DPS[m].min()], rank[RATES_DPS[m].max()]) for m in (used, true_range)]
    return abs(ends[0][0] - ends[1][0]), abs(ends[0][1] - ends[1][1])


def run_unit(seed: int, methods=("robust", "slope")) -> list[UnitResult]:
    truth, sigma_lsb = make_unit(seed)
    run, inputs = simulate_run(truth, seed)
    true_range, range_fit, true_mean, true_sigma = unit_truth_line(truth, sigma_lsb, inputs)
    ch = truth.channels[CHANNEL]
    results = []
    for method in methods:
        cal = calibrate_run(run, method=method, channels=[CHANNEL])[0]
        used = np.array([s.used for s in cal.steps])
        low, high = _end_offsets(used, true_range)
        # The engine's range and weights on the noise-free means: with a cubic inside the range
        # the best line depends on the weights, and the weights' own noise is not white noise
        # of the means. The bound itself uses the true sigmas.
        stderr = np.array([s.stderr_lsb for s in cal.steps], dtype=float)
        true_fit = wls_line(RATES_DPS[used], true_mean[used], stderr[used])
        crb = wls_line(RATES_DPS[used], true_mean[used], true_sigma[used]).covariance
        results.append(UnitResult(
            seed=seed, method=method,
            offset_error_lsb=cal.zero_offset_lsb - true_fit.offset_lsb,
            sensitivity_error=cal.sensitivity - true_fit.sensitivity,
            offset_stderr=cal.zero_offset_stderr, sensitivity_stderr=cal.sensitivity_stderr,
            offset_crb=float(crb[0, 0]), sensitivity_crb=float(crb[1, 1]),
            offset_error_true_range_lsb=cal.zero_offset_lsb - range_fit.offset_lsb,
            sensitivity_error_true_range=cal.sensitivity - range_fit.sensitivity,
            offset_crb_true_range=float(range_fit.covariance[0, 0]),
            sensitivity_crb_true_range=float(range_fit.covariance[1, 1]),
            offset_error_tangent_lsb=cal.zero_offset_lsb - ch.offset_lsb
            - ch.sensitivity_lsb_per_unit * (inputs[0] - RATES_DPS[0]),
            sensitivity_error_tangent=cal.sensitivity - ch.sensitivity_lsb_per_unit,
            low_end_steps=low, high_end_steps=high))
    return results


def summarise(results: list[UnitResult]) -> dict:
    """The acceptance figures over units, for one method."""
    def mean(values):
        return float(np.mean(values))
    return {
        "units": len(results),
        "offset_mse_over_crb": mean([r.offset_error_lsb ** 2 / r.offset_crb for r in results]),
        "sensitivity_mse_over_crb": mean([r.sensitivity_error ** 2 / r.sensitivity_crb
                                          for r in results]),
        "offset_true_range_mse_over_crb": mean([r.offset_error_true_range_lsb ** 2
                                                / r.offset_crb_true_range for r in results]),
        "sensitivity_true_range_mse_over_crb": mean([r.sensitivity_error_true_range ** 2
                                                     / r.sensitivity_crb_true_range
                                                     for r in results]),
        "offset_tangent_mse_over_crb": mean([r.offset_error_tangent_lsb ** 2 / r.offset_crb
                                             for r in results]),
        "sensitivity_tangent_mse_over_crb": mean([r.sensitivity_error_tangent ** 2
                                                  / r.sensitivity_crb for r in results]),
        "range_ends_within_one_step": mean([r.low_end_steps <= 1 and r.high_end_steps <= 1
                                            for r in results]),
        "offset_ci95_coverage": mean([abs(r.offset_error_lsb) <= 1.96 * r.offset_stderr
                                      for r in results]),
        "sensitivity_ci95_coverage": mean([abs(r.sensitivity_error) <= 1.96 * r.sensitivity_stderr
                                           for r in results]),
    }


def monte_carlo(seeds, methods=("robust", "slope")) -> dict[str, dict]:
    results = [r for seed in seeds for r in run_unit(seed, methods)]
    return {m: summarise([r for r in results if r.method == m]) for m in methods}

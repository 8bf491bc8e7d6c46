"""Monte Carlo of the engine against simulated truth (shared by the test and bench/).

Each unit is agent.sim.wimu.UnitTruth.from_seed(seed) sampled through SensorModel at known table
rates (no ptys), on the aligned gyro_z_440 output, with the simulator's default truth: the
unit's bias random walk and its temperature coefficient while the temperature rises from
power-on, realistic white noise drawn per unit, quantisation, clipping at the ADC's 0 and 4095
on both ends of a +-700 deg/s sweep (the paper's monotonic staircase, 3 s steps framed by 10 s
zero dwells as the stored profiles are), glitch samples and the unit's cubic. `world="white"`
is the one other world: walk, temperature coefficient and cubic off, the temperature held: a
line in white step noise, where the Cramer-Rao bound is the efficiency figure. (On a monotonic
staircase a cubic inside the range is a smooth function of time, as a drift is; the engine
then states the wider uncertainty of a drift, and no white-noise bound applies.)

Truth, per unit, computed from the parameters and the simulator's own walk path, never from
the estimator:
- noise-free step means: the expected code of every step and its per-sample variance, summing
  the rounded, clipped Gaussian over codes (offset, sensitivity, cubic; no walk, no temperature);
- the true linear range: the robust rule run on those means with the true standard errors;
- the true sensitivity: the generalised least-squares line, in covariance form with the
  unit's true walk intensity and white sigmas, through the noise-free means over the engine's
  range (with a cubic inside the range the best line depends on its range; the IEEE
  definition); its variance there is the Cramer-Rao bound of the sensitivity;
- the true run-mean bias: the noise-free code at zero rate plus the mean, over the samples of
  the steps in the range, of the temperature term and the walk as the simulator drew them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agent.sim.wimu import SensorModel, UnitTruth, kinematics
from app.calibration import calibrate_run
from app.calibration.linear_range import robust_linear_range
from app.calibration.step_stats import PINNED_FRACTION
from app.calibration.walk import REFERENCE_TEMP_DEGC
from app.contracts.channels import CHANNELS
from app.contracts.orientation import Mount
from app.contracts.profiles import PROGRAM_ACCEL_DPS2, PROGRAM_SETTLE_S
from app.contracts.rundir import Channel, RunData, StepData

CHANNEL = "gyro_z_440"
COLUMN = [c[0] for c in CHANNELS].index(CHANNEL)
SAMPLE_RATE_HZ = 200.0
SAMPLES_PER_STEP = 600
ZERO_SAMPLES = 2000               # 10 s at 200 Hz, the stored profiles' zero dwells
GAP_S = 1.0                       # ramp and settle between steps
RATES_DPS = np.array([0.0, *np.arange(-700.0, 701.0, 25.0)[np.arange(-700, 701, 25) != 0], 0.0])
WORLDS = ("drift", "white")


@dataclass(frozen=True)
class StepPlan:
    """A step table as the simulation runs it: rates, samples per step, the gap before each."""

    rates_dps: np.ndarray
    samples: np.ndarray
    gap_s: np.ndarray

    @classmethod
    def of_profile(cls, steps) -> StepPlan:
        """From app.contracts.profiles PlannedSteps: ramps at PROGRAM_ACCEL_DPS2, settle."""
        rates = np.array([s.commanded_rate_dps for s in steps])
        ramps_s = np.abs(np.diff(rates, prepend=0.0)) / PROGRAM_ACCEL_DPS2 + PROGRAM_SETTLE_S
        return cls(rates, np.array([round(s.dwell_s * SAMPLE_RATE_HZ) for s in steps]), ramps_s)


# The paper's monotonic staircase, 3 s steps, 10 s zero dwells.
STAIRCASE = StepPlan(RATES_DPS, np.where(RATES_DPS == 0, ZERO_SAMPLES, SAMPLES_PER_STEP),
                     np.full(RATES_DPS.size, GAP_S))
GLITCH_P = 1e-3
RAIL_MAX_CODE = 4095


@dataclass
class UnitResult:
    seed: int
    method: str
    offset_error_lsb: float        # run-mean zero-rate code, against the truth
    sensitivity_error: float
    offset_stderr: float
    sensitivity_stderr: float
    sensitivity_crb: float         # variance
    offset_expanded: float         # the stored budget's expanded uncertainties (k = 2)
    sensitivity_expanded: float
    low_end_steps: int             # how many steps the range's ends are off the true ones
    high_end_steps: int
    flagged: bool


def make_unit(seed: int, world: str = "drift") -> tuple[UnitTruth, float]:
    """The unit and its white noise sigma [lsb] on CHANNEL (between about 0.6 and 2 lsb)."""
    if world not in WORLDS:
        raise ValueError(f"world {world!r}: expected one of {', '.join(WORLDS)}")
    truth = UnitTruth.from_seed(seed)
    rng = np.random.default_rng([seed, 1])
    ch = truth.channels[CHANNEL]
    sigma_lsb = rng.uniform(0.6, 2.0)
    ch.noise_density_per_rthz = sigma_lsb / (abs(ch.sensitivity_lsb_per_unit)
                                             * math.sqrt(SAMPLE_RATE_HZ / 2))
    if world == "white":
        ch.bias_walk_lsb_per_rts = 0.0
        ch.temp_coeff_lsb_per_degC = 0.0
        ch.cubic_lsb_per_unit3 = 0.0
    return truth, float(SensorModel(truth, SAMPLE_RATE_HZ, seed=0).noise_lsb[COLUMN])


@dataclass(frozen=True)
class SimulatedRun:
    run: RunData
    inputs: np.ndarray              # the true input of CHANNEL at each step
    drift_lsb: list[np.ndarray]     # per step, per sample: temperature term + walk


def simulate_run(truth: UnitTruth, seed: int, world: str = "drift",
                 plan: StepPlan = STAIRCASE) -> SimulatedRun:
    """A rate run of `plan`, the temperature rising from power-on at t = 0."""
    model = SensorModel(truth, SAMPLE_RATE_HZ, seed=seed)
    glitch_rng = np.random.default_rng([seed, 2])
    sizes = plan.samples
    starts_s = np.cumsum(plan.gap_s + np.concatenate(([0.0], sizes[:-1] / SAMPLE_RATE_HZ)))
    # All steps sampled in one call: one sample() per run is fast.
    t_s = np.concatenate([s + np.arange(n) / SAMPLE_RATE_HZ for s, n in zip(starts_s, sizes,
                                                                            strict=True)])
    rate_dps = np.repeat(plan.rates_dps, sizes)
    temp_degC = truth.temperature_degC(t_s) if world == "drift" else np.full(t_s.size, 25.0)
    omega, force, field = kinematics(Mount.parse("+z"), 0.0, 0.0, np.zeros(t_s.size), rate_dps,
                                     np.zeros(t_s.size))
    codes = model.sample(t_s, omega, force, field, temp_degC).astype(np.int64)
    ch = truth.channels[CHANNEL]
    drift = (model.last_walk_lsb[:, COLUMN]
             + ch.temp_coeff_lsb_per_degC * (temp_degC - REFERENCE_TEMP_DEGC))
    hit = glitch_rng.random(t_s.size) < GLITCH_P
    codes[hit, COLUMN] = glitch_rng.integers(0, RAIL_MAX_CODE + 1, hit.sum())
    first = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    inputs = model.channel_inputs(omega[first], force[first], field[first],
                                  np.full(sizes.size, 25.0))
    cuts = np.cumsum(sizes)[:-1]
    steps = [StepData(i, float(plan.rates_dps[i]), t, r, c) for i, (t, r, c) in enumerate(zip(
        np.split(t_s, cuts), np.split(rate_dps, cuts), np.split(codes, cuts), strict=True))]
    header = {"stimulus": "rate", "sample_rate_hz": SAMPLE_RATE_HZ, "aligned_axis": "z",
              "aligned_sign": 1, "radius_m": None, "centripetal_sign": None,
              "device_serial": truth.serial}
    run = RunData(Path("montecarlo"), header, [Channel(*c) for c in CHANNELS], steps)
    return SimulatedRun(run, inputs[:, COLUMN], np.split(drift, cuts))


def gls_line(x: np.ndarray, y: np.ndarray, var: np.ndarray, t_s: np.ndarray, dur_s: np.ndarray,
             walk_lsb_per_rts: float) -> tuple[np.ndarray, np.ndarray]:
    """(offset at t_s[0], sensitivity) and their covariance, in covariance form: V = white
    + walk (q^2 min(t_i, t_j) from the first step, plus q^2 d/12 of averaging within a step)."""
    q2 = walk_lsb_per_rts ** 2
    since_s = t_s - t_s[0]
    v = np.diag(var + q2 * dur_s / 12) + q2 * np.minimum.outer(since_s, since_s)
    design = np.column_stack((np.ones_like(x), x))
    v_inv_x = np.linalg.solve(v, design)
    covariance = np.linalg.inv(design.T @ v_inv_x)
    return covariance @ (v_inv_x.T @ y), covariance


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


def noise_free_steps(truth: UnitTruth, sigma_lsb: float, inputs: np.ndarray, plan: StepPlan):
    """(true range mask, noise-free means, true standard errors) of CHANNEL's steps."""
    ch = truth.channels[CHANNEL]
    mu = ch.offset_lsb + ch.sensitivity_lsb_per_unit * inputs + ch.cubic_lsb_per_unit3 * inputs ** 3
    moments = [quantised_moments(m, sigma_lsb) for m in mu]
    mean = np.array([m[0] for m in moments])
    sigma = np.sqrt(np.array([m[1] for m in moments]) / plan.samples)
    saturated = np.array([m[2] >= PINNED_FRACTION for m in moments])
    usable = sigma > 0
    true_range = robust_linear_range(plan.rates_dps, mean, np.where(usable, sigma, 1.0), saturated,
                                     usable & ~saturated).in_range
    return true_range, mean, sigma


def _end_offsets(rates_dps: np.ndarray, used: np.ndarray,
                 true_range: np.ndarray) -> tuple[int, int]:
    """Steps between the estimated and the true range ends, in sweep order."""
    rank = {x: i for i, x in enumerate(np.unique(rates_dps))}
    ends = [(rank[rates_dps[m].min()], rank[rates_dps[m].max()]) for m in (used, true_range)]
    return abs(ends[0][0] - ends[1][0]), abs(ends[0][1] - ends[1][1])


def run_unit(seed: int, methods=("robust",), world: str = "drift",
             plan: StepPlan = STAIRCASE) -> list[UnitResult]:
    truth, sigma_lsb = make_unit(seed, world)
    sim = simulate_run(truth, seed, world, plan)
    rates = plan.rates_dps
    true_range, true_mean, true_sigma = noise_free_steps(truth, sigma_lsb, sim.inputs, plan)
    walk = truth.channels[CHANNEL].bias_walk_lsb_per_rts
    t_s = np.array([s.t_s.mean() for s in sim.run.steps])
    dur_s = np.array([np.ptp(s.t_s) for s in sim.run.steps])
    results = []
    for method in methods:
        cal = calibrate_run(sim.run, method=method, channels=[CHANNEL])[0]
        used = np.array([s.used for s in cal.steps])
        low, high = _end_offsets(rates, used, true_range)
        line, covariance = gls_line(rates[used], true_mean[used], true_sigma[used] ** 2,
                                    t_s[used], dur_s[used], walk)
        # The noise-free code at zero rate plus the drift as drawn, over the range's samples.
        drift = np.concatenate([d for d, u in zip(sim.drift_lsb, used, strict=True) if u])
        true_offset = float(true_mean[rates == 0][0]) + float(drift.mean())
        budgets = {b.quantity: b.expanded for b in cal.budgets}
        results.append(UnitResult(
            seed=seed, method=method, offset_error_lsb=cal.zero_offset_lsb - true_offset,
            sensitivity_error=cal.sensitivity - line[1], offset_stderr=cal.zero_offset_stderr,
            sensitivity_stderr=cal.sensitivity_stderr, sensitivity_crb=float(covariance[1, 1]),
            offset_expanded=budgets["zero_offset_lsb"],
            sensitivity_expanded=budgets["sensitivity"], low_end_steps=low,
            high_end_steps=high, flagged=bool(cal.flags)))
    return results


def summarise(results: list[UnitResult]) -> dict:
    """The acceptance figures over units, for one method."""
    def mean(values):
        return float(np.mean(values))
    sensitivity_rms = math.sqrt(mean([r.sensitivity_error ** 2 for r in results]))
    return {
        "units": len(results),
        "sensitivity_mse_over_crb": mean([r.sensitivity_error ** 2 / r.sensitivity_crb
                                          for r in results]),
        "sensitivity_rms_error": sensitivity_rms,
        "sensitivity_rms_stated": math.sqrt(mean([r.sensitivity_stderr ** 2 for r in results])),
        "offset_rms_error_lsb": math.sqrt(mean([r.offset_error_lsb ** 2 for r in results])),
        "offset_rms_stated_lsb": math.sqrt(mean([r.offset_stderr ** 2 for r in results])),
        # The simulator's table is exact and its mount is the truth's, so an interval is
        # k = 1.96 times the statistical (Type A) part; the budget's Type B terms cover what
        # the simulator does not have (they are reported beside it).
        "sensitivity_ci95_coverage": mean([abs(r.sensitivity_error) <= 1.96 * r.sensitivity_stderr
                                           for r in results]),
        "offset_ci95_coverage": mean([abs(r.offset_error_lsb) <= 1.96 * r.offset_stderr
                                      for r in results]),
        "sensitivity_budget_coverage": mean([abs(r.sensitivity_error) <= r.sensitivity_expanded
                                             for r in results]),
        "range_ends_within_one_step": mean([r.low_end_steps <= 1 and r.high_end_steps <= 1
                                            for r in results]),
        "flagged": mean([r.flagged for r in results]),
    }


def monte_carlo(seeds, methods=("robust",), world: str = "drift",
                plan: StepPlan = STAIRCASE) -> dict[str, dict]:
    results = [r for seed in seeds for r in run_unit(seed, methods, world, plan)]
    return {m: summarise([r for r in results if r.method == m]) for m in methods}

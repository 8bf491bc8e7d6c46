"""A channel's line when its bias drifts: generalised least squares with a walking bias.

The step means of one run (a zero-rate dwell cut into WINDOW_S windows, so the bias is
followed in time through the start, the end and every return to zero) are modelled as

    y_k = S x_k + c_T (T_k - 25 degC) + u_k + e_k,   e_k ~ N(0, sigma_k^2 + q^2 d_k / 12)
    u_{k+1} - u_k ~ N(0, q^2 (t_{k+1} - t_k))

u the bias, a random walk of intensity q (lsb/sqrt(s)) with a flat prior on its level; c_T the
bias temperature coefficient, a column only where the temperature channel spans
TEMPCO_MIN_SPAN_DEGC (else the temperature's drift is carried by the walk).

q: restricted maximum likelihood over every window of the fit (app.calibration.unit.walk, the
unit model's REML: the same model, one output of one run), with a cubic in x beside the line
so that curvature inside the range is not read as walk; kept only when the likelihood ratio
against no walk shows one (WALK_LR_THRESHOLD), and then taken at its upper one-sided 95 %
profile limit (a run sees the walk with few degrees of freedom; the point estimate
under-covers). The zero-rate windows alone may reject that q (the table at rest shows
the bias still while the spinning steps would need a walk to hide a misfit): then theirs.

Given q, the joint posterior of (S, c_T, u) is a dense solve (a run has at most a few hundred
windows). S is the line's (a secant over its range). The bias is read from the same solve with
the cubic column (where identifiable), so a line's misfit at the spinning steps does not leak
into it: `offset_lsb` is the bias averaged over the run's windows (the calibration's zero
offset, the run's mean code at zero input), and the bias referred to 25 degC.

chi2 is the whitened residual sum (data misfit plus the walk's increments), dof = n - p - 1.
The stated standard errors are multiplied by the Birge ratio sqrt(chi2/dof) whenever it
exceeds 1, and `poor_fit` is set when P(chi2 >= observed) < POOR_FIT_P, for QA to see.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.contracts.calibration import Estimate

from .unit.walk import LOG_Q_BOUNDS, LOG_Q_TOLERANCE, MIN_GAP_S, walk_gls

# scipy is imported where it is used: it costs ~2 s of CPU to import, and a server
# starts (and serves pages and ingest) without analysing anything.
REFERENCE_TEMP_DEGC = 25.0
TEMPCO_MIN_SPAN_DEGC = 0.2
POOR_FIT_P = 1e-3
WINDOW_S = 1.0
# "No walk": well below what a run of minutes can see (the REML search's lower bound).
STILL_LSB_PER_RTS = 1e-4
# The walk is fitted when REML's likelihood ratio against STILL exceeds this, the 0.1 % point
# of chi2 with 1 dof (0.05 % for the boundary test): a spurious walk costs a monotonic staircase
# much of its precision, and a real one of minutes is far past it.
WALK_LR_THRESHOLD = 10.83
# The zero-rate windows reject the steps' walk when their likelihood ratio exceeds the 0.1 %
# point of chi2 with 1 dof; they need a few windows to say anything.
ZERO_DWELL_LR_THRESHOLD = 10.83
MIN_ZERO_WINDOWS = 4
# The walk used is REML's upper one-sided 95 % profile limit (chi2 with 1 dof at 90 %).
Q_INTERVAL_DELTA = 2.71


@dataclass(frozen=True)
class DriftFit:
    sensitivity: float
    offset_lsb: float               # the bias averaged over the fitted windows (run mean)
    covariance: np.ndarray          # 2x2 (offset, sensitivity), Birge-inflated
    chi2: float
    dof: int
    birge_ratio: float              # sqrt(chi2 / dof); the errors are scaled by max(1, it)
    poor_fit: bool
    walk_lsb_per_rts: float
    tempco_lsb_per_degC: tuple[float, float] | None   # (value, stderr), inflated
    offset_25c_lsb: tuple[float, float] | None
    t_s: np.ndarray                 # the windows' mid-times
    bias_lsb: np.ndarray            # the bias (walk + temperature term) at each window

    def estimates(self) -> tuple[Estimate, Estimate]:
        """(zero offset, sensitivity) with their standard errors."""
        offset_u, sensitivity_u = np.sqrt(np.diag(self.covariance))
        return (Estimate(self.offset_lsb, float(offset_u)),
                Estimate(self.sensitivity, float(sensitivity_u)))

    def bias_at(self, t_s: np.ndarray) -> np.ndarray:
        """The fitted bias at times t_s (linear between windows, held beyond the ends)."""
        return np.asarray(np.interp(np.asarray(t_s, dtype=np.float64), self.t_s, self.bias_lsb))


def _walk_precision(t_s: np.ndarray, q: float) -> np.ndarray:
    p = 1.0 / (q * q * np.maximum(np.diff(t_s), MIN_GAP_S))
    precision = np.diag(np.concatenate((p, [0.0])) + np.concatenate(([0.0], p)))
    idx = np.arange(p.size)
    precision[idx, idx + 1] = precision[idx + 1, idx] = -p
    return precision


class _Posterior:
    """The joint posterior of (beta, u) given q, and REML's -2 log likelihood at q."""

    def __init__(self, t_s: np.ndarray, dur_s: np.ndarray, design: np.ndarray, y: np.ndarray,
                 var: np.ndarray, q: float):
        n, p = design.shape
        w = 1.0 / (var + q * q * dur_s / 12.0)
        gaps = np.maximum(np.diff(t_s), MIN_GAP_S)
        normal = np.zeros((p + n, p + n))
        normal[:p, :p] = design.T @ (w[:, None] * design)
        normal[:p, p:] = (w[:, None] * design).T
        normal[p:, :p] = normal[:p, p:].T
        normal[p:, p:] = np.diag(w) + _walk_precision(t_s, q)
        rhs = np.concatenate((design.T @ (w * y), w * y))
        self.q = q
        self.posterior = np.linalg.inv(normal)
        self.theta = self.posterior @ rhs
        u = self.theta[p:]
        # The whitened residual sum: data misfit plus the walk's own increments.
        residual = y - design @ self.theta[:p] - u
        self.chi2 = float((w * residual ** 2).sum() + (np.diff(u) ** 2 / (q * q * gaps)).sum())
        self.minus_two_log_l = float(-np.log(w).sum() + np.log(q * q * gaps).sum()
                                     + np.linalg.slogdet(normal)[1] + self.chi2)


def _upper_q(t_s: np.ndarray, dur_s: np.ndarray, design: np.ndarray, y: np.ndarray,
             var: np.ndarray, found: _Posterior) -> float:
    """The walk at REML's upper profile limit (-2 log L up by Q_INTERVAL_DELTA): a run of
    minutes sees the walk with a few tens of degrees of freedom, and the slope's variance grows
    with it, so the point estimate alone under-covers."""
    def excess(log_q: float) -> float:
        at = _Posterior(t_s, dur_s, design, y, var, math.exp(log_q))
        return at.minus_two_log_l - found.minus_two_log_l - Q_INTERVAL_DELTA
    from scipy.optimize import brentq

    low, high = math.log(found.q), LOG_Q_BOUNDS[1]
    if excess(high) <= 0:
        return math.exp(high)
    return math.exp(brentq(excess, low, high, xtol=LOG_Q_TOLERANCE))


def _checked_by_zero_dwells(t_s: np.ndarray, dur_s: np.ndarray, x: np.ndarray, y: np.ndarray,
                            var: np.ndarray, q: float) -> float:
    """q, unless the zero-rate windows alone reject it (a walk the spinning steps need to
    explain their misfit, where the table at rest shows the bias still): then theirs, so the
    misfit shows in chi2 instead of vanishing into the walk."""
    zero = x == 0
    if q <= STILL_LSB_PER_RTS or zero.sum() < MIN_ZERO_WINDOWS:
        return q
    t0, y0, v0, d0 = t_s[zero], y[zero], var[zero], dur_s[zero]
    none = np.zeros((t0.size, 0))
    q_zero = walk_gls(t0, y0, v0, d0, none).q_lsb_per_rts
    if q <= q_zero:
        return q
    ratio = (_Posterior(t0, d0, none, y0, v0, q).minus_two_log_l
             - _Posterior(t0, d0, none, y0, v0, q_zero).minus_two_log_l)
    return q_zero if ratio > ZERO_DWELL_LR_THRESHOLD else q


def drift_line(t_s: np.ndarray, dur_s: np.ndarray, x: np.ndarray, y: np.ndarray,
               var: np.ndarray, temp_degC: np.ndarray | None = None) -> DriftFit:
    """Fit windows in time order (t_s increasing); var are the means' white variances."""
    t_s, dur_s, x, y, var = (np.asarray(a, dtype=np.float64) for a in (t_s, dur_s, x, y, var))
    columns = [x]
    use_temp = (temp_degC is not None and np.ptp(temp_degC) >= TEMPCO_MIN_SPAN_DEGC)
    if use_temp:
        columns.append(np.asarray(temp_degC, dtype=np.float64) - REFERENCE_TEMP_DEGC)
    design = np.column_stack(columns)
    n, p = design.shape
    # The walk is found with a cubic in x beside the line, where one is identifiable: a cubic
    # inside the range is a smooth function of time on a staircase, and REML would read it as
    # walk. The line itself is then fitted without it (a secant over its range); its misfit,
    # if any, is chi2's to show.
    curved = (np.column_stack((design, x ** 3)) if np.unique(x).size >= 4 else design)
    found_q = walk_gls(t_s, y, var, dur_s, curved).q_lsb_per_rts
    found = _Posterior(t_s, dur_s, curved, y, var, found_q)
    still = _Posterior(t_s, dur_s, curved, y, var, STILL_LSB_PER_RTS)
    q_bound = _upper_q(t_s, dur_s, curved, y, var, found)
    shown = still.minus_two_log_l - found.minus_two_log_l > WALK_LR_THRESHOLD
    q = _checked_by_zero_dwells(t_s, dur_s, x, y, var, q_bound if shown else STILL_LSB_PER_RTS)
    line = _Posterior(t_s, dur_s, design, y, var, q)
    # The bias is read with the cubic beside the line (where identifiable), so the line's
    # misfit at the spinning steps does not leak into it: offset_lsb is the run's mean code at
    # zero input, the conversion reads zero there.
    bias = _Posterior(t_s, dur_s, curved, y, var, q) if curved is not design else line
    chi2, pc = line.chi2, curved.shape[1]
    dof = n - p - 1
    birge = math.sqrt(chi2 / dof) if dof > 0 else float("nan")
    from scipy.stats import chi2 as chi2_distribution

    p_value = float(chi2_distribution.sf(chi2, dof)) if dof > 0 else 1.0
    scale2 = max(1.0, birge) ** 2 if dof > 0 else 1.0
    weights = np.full(n, 1.0 / n) if not dur_s.sum() > 0 else dur_s / dur_s.sum()
    u = bias.theta[pc:]
    temp_term = np.zeros(n) if not use_temp else bias.theta[1] * design[:, 1]
    # offset = sum_k a_k (u_k + c_T (T_k - 25)): its gradient on (S, [c_T], [cubic], u)
    g_offset = np.zeros(pc + n)
    g_offset[pc:] = weights
    if use_temp:
        g_offset[1] = float(weights @ design[:, 1])
    g_sens = np.zeros(pc + n)
    g_sens[0] = 1.0
    g = np.vstack((g_offset, g_sens))
    covariance = g @ bias.posterior @ g.T
    # S and its variance are the line's; its covariance with the offset is the bias fit's.
    covariance[1, 1] = line.posterior[0, 0]
    if not shown:
        # A walk the data cannot show may still be there up to q_bound: the estimate stays the
        # still one (a spurious walk costs efficiency), the stated variances are the larger of
        # the two (a short monotonic run aliases a walk it cannot see into its slope).
        line_b = _Posterior(t_s, dur_s, design, y, var, q_bound)
        bias_b = _Posterior(t_s, dur_s, curved, y, var, q_bound) if curved is not design \
            else line_b
        covariance[0, 0] = max(covariance[0, 0], float(g_offset @ bias_b.posterior @ g_offset))
        covariance[1, 1] = max(covariance[1, 1], float(line_b.posterior[0, 0]))
    covariance[0, 1] = covariance[1, 0] = float(np.clip(
        covariance[0, 1], -math.sqrt(covariance[0, 0] * covariance[1, 1]),
        math.sqrt(covariance[0, 0] * covariance[1, 1])))
    covariance *= scale2
    tempco = offset_25c = None
    if use_temp:
        g_25 = np.zeros(pc + n)
        g_25[pc:] = weights
        tempco = (float(bias.theta[1]), float(math.sqrt(bias.posterior[1, 1] * scale2)))
        offset_25c = (float(weights @ u), float(math.sqrt(g_25 @ bias.posterior @ g_25 * scale2)))
    return DriftFit(sensitivity=float(line.theta[0]), offset_lsb=float(g_offset @ bias.theta),
                    covariance=covariance, chi2=chi2, dof=dof, birge_ratio=birge,
                    poor_fit=p_value < POOR_FIT_P, walk_lsb_per_rts=float(q),
                    tempco_lsb_per_degC=tempco, offset_25c_lsb=offset_25c, t_s=t_s,
                    bias_lsb=u + temp_term)

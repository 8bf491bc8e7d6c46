"""Generalised least squares for one output whose bias walks: the unit model's core fit.

Step means y (one per step, in time order) of one output are modelled as

    y_k = X_k beta + u_k + e_k,     e_k ~ N(0, sigma_k^2 + q^2 d_k / 12)
    u_{k+1} - u_k ~ N(0, q^2 (t_{k+1} - t_k))

X the stimulus terms (rates, specific force, a cubic), u the bias: a random walk of intensity
q (lsb per sqrt(s)) with a flat prior on its level, so temperature drift and the walk between
runs are both carried by it, and d_k the step's duration (a step mean averages the walk over
its window: q^2 d / 12 about the value at its middle). The bias is therefore estimated at a
time, not as a constant: `level` is u at the last step, the unit's state when the plan ends.

The walk's precision matrix is tridiagonal, so the fit is O(n p^2): the u are eliminated
with one banded Cholesky factor of H = W + P (W the white precisions, P the walk's). q is
found by restricted maximum likelihood (REML), one bounded scalar search in log q. The
covariance returned is the exact posterior covariance given q (flat priors), not rescaled by
chi2: with the walk in the model it is the stated uncertainty, and the Monte Carlo checks it.

Failure modes: fewer steps than parameters + 2, or a design without full rank, raise
ValueError naming the problem.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# scipy is imported where it is used: it costs ~2 s of CPU to import, and a server
# starts (and serves pages and ingest) without analysing anything.

# The walk's search range, lsb per sqrt(second): from a bias that is constant for hours to one
# that wanders by more than an lsb a second (a broken part, which the fit should still see).
LOG_Q_BOUNDS = (math.log(1e-4), math.log(2.0))
LOG_Q_TOLERANCE = 0.01
# Steps closer than this are treated as this far apart (the walk's precision stays finite).
MIN_GAP_S = 1e-3


@dataclass(frozen=True)
class WalkFit:
    beta: np.ndarray            # (p,) stimulus coefficients
    level: float                # u at the reference time (default: the last step)
    covariance: np.ndarray      # (p + 1, p + 1): beta..., level
    q_lsb_per_rts: float
    chi2: float                 # whitened residual sum of squares at q
    dof: int
    n: int


@dataclass(frozen=True)
class _Terms:
    chol: np.ndarray
    w: np.ndarray
    s: np.ndarray               # X'QX
    xqy: np.ndarray
    yqy: float
    minus_two_log_l: float


def _terms(t_s: np.ndarray, y: np.ndarray, var: np.ndarray, dur_s: np.ndarray, x: np.ndarray,
           q: float) -> _Terms:
    w = 1.0 / (var + q * q * dur_s / 12.0)
    gaps = np.maximum(np.diff(t_s), MIN_GAP_S)
    p = 1.0 / (q * q * gaps)
    diag = w.copy()
    diag[:-1] += p
    diag[1:] += p
    banded = np.zeros((2, t_s.size))
    banded[0, 1:] = -p
    banded[1] = diag
    from scipy.linalg import cho_solve_banded, cholesky_banded

    chol = cholesky_banded(banded, lower=False)
    wx, wy = w[:, None] * x, w * y
    z = cho_solve_banded((chol, False), np.column_stack((wx, wy)))
    s = x.T @ wx - wx.T @ z[:, :-1]
    xqy = x.T @ wy - wx.T @ z[:, -1]
    yqy = float(y @ wy - wy @ z[:, -1])
    sign, logdet_s = np.linalg.slogdet(s) if s.size else (1.0, 0.0)
    if sign <= 0:
        raise ValueError("the stimulus terms are not all excited (the design is singular)")
    beta = np.linalg.solve(s, xqy) if s.size else np.zeros(0)
    chi2 = yqy - float(beta @ xqy)
    minus_two_log_l = (-np.log(w).sum() - np.log(p).sum() + 2 * np.log(chol[1]).sum()
                       + logdet_s + chi2)
    return _Terms(chol, w, s, xqy, yqy, float(minus_two_log_l))


def walk_gls(t_s: np.ndarray, y: np.ndarray, var: np.ndarray, dur_s: np.ndarray,
             x: np.ndarray, q: float | None = None, t_ref_s: float | None = None) -> WalkFit:
    """Fit one output; `q` None estimates the walk by REML, else it is taken as given.

    t_s must increase (step mid-times, seconds on one clock for all runs). `level` is the
    bias at t_ref_s (default: the last step's middle); the walk from the last step to it adds
    q^2 (t_ref_s - t_last) to its variance.
    """
    n, p = x.shape
    if n < p + 2:
        raise ValueError(f"{n} steps for {p} stimulus terms and a walking bias: expected at "
                         f"least {p + 2}")
    if np.any(np.diff(t_s) < 0):
        raise ValueError("steps must be in time order")
    from scipy.linalg import cho_solve_banded
    from scipy.optimize import minimize_scalar

    if q is None:
        found = minimize_scalar(
            lambda log_q: _terms(t_s, y, var, dur_s, x, math.exp(log_q)).minus_two_log_l,
            bounds=LOG_Q_BOUNDS, method="bounded", options={"xatol": LOG_Q_TOLERANCE})
        q = math.exp(float(found.x))
    terms = _terms(t_s, y, var, dur_s, x, q)
    s_inv = np.linalg.inv(terms.s) if p else np.zeros((0, 0))
    beta = s_inv @ terms.xqy
    # The last step's walk state, and its covariance with beta (block inverse of the normal
    # matrix [[X'WX, X'W], [WX, H]]).
    e_last = np.zeros(n)
    e_last[-1] = 1.0
    h = cho_solve_banded((terms.chol, False), e_last)
    g = x.T @ (terms.w * h)
    level = float(h @ (terms.w * (y - x @ beta)))
    covariance = np.empty((p + 1, p + 1))
    covariance[:p, :p] = s_inv
    covariance[:p, p] = covariance[p, :p] = -s_inv @ g
    ahead_s = max(0.0, (t_ref_s if t_ref_s is not None else t_s[-1]) - float(t_s[-1]))
    covariance[p, p] = h[-1] + g @ s_inv @ g + q * q * ahead_s
    chi2 = terms.yqy - float(beta @ terms.xqy)
    return WalkFit(beta=beta, level=level, covariance=covariance, q_lsb_per_rts=q,
                   chi2=chi2, dof=n - p - 1, n=n)

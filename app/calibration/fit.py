"""The weighted least-squares straight line y = offset + sensitivity * x through step means.

Weights are 1/sigma^2 with sigma the steps' standard errors taken as absolute (not rescaled by
chi2): with the true sigmas this covariance is the Cramer-Rao bound for white step noise.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LineFit:
    offset_lsb: float
    sensitivity: float              # lsb per stimulus unit
    covariance: np.ndarray          # 2x2, order (offset, sensitivity)
    chi2: float
    dof: int

    @property
    def offset_stderr(self) -> float:
        return float(np.sqrt(self.covariance[0, 0]))

    @property
    def sensitivity_stderr(self) -> float:
        return float(np.sqrt(self.covariance[1, 1]))

    def predict(self, x: np.ndarray) -> np.ndarray:
        return self.offset_lsb + self.sensitivity * np.asarray(x, dtype=np.float64)

    def prediction_variance(self, x: np.ndarray) -> np.ndarray:
        """Variance of the fitted line at x (not of a new measurement there)."""
        x = np.asarray(x, dtype=np.float64)
        c = self.covariance
        return np.asarray(c[0, 0] + 2 * x * c[0, 1] + x * x * c[1, 1], dtype=np.float64)


def wls_line(x: np.ndarray, y: np.ndarray, sigma: np.ndarray) -> LineFit:
    """Closed-form WLS line; needs at least two distinct x."""
    x, y, sigma = (np.asarray(a, dtype=np.float64) for a in (x, y, sigma))
    w = 1.0 / sigma ** 2
    s, sx, sy = w.sum(), (w * x).sum(), (w * y).sum()
    sxx, sxy = (w * x * x).sum(), (w * x * y).sum()
    det = s * sxx - sx * sx
    if not det > 0:
        raise ValueError("a line needs at least two steps at different stimuli")
    sensitivity = (s * sxy - sx * sy) / det
    offset = (sxx * sy - sx * sxy) / det
    covariance = np.array([[sxx, -sx], [-sx, s]]) / det
    residual = y - offset - sensitivity * x
    return LineFit(offset_lsb=float(offset), sensitivity=float(sensitivity), covariance=covariance,
                   chi2=float((w * residual ** 2).sum()), dof=int(x.size - 2))

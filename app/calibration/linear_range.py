"""The linear range: which steps lie on the straight line.

robust (default): start from the zero-stimulus step and its nearest neighbours and grow outward,
one step per side per round. A step joins while it lies on the line fitted so far within
Z_SIGMA of its own standard error combined with the line's prediction error there, plus a small
model-error allowance. One step off
the line with the next one back on it is an outlier: excluded, counted, and growth goes on. Two in
a row end the range on that side, so does a saturated step (nothing past a rail is linear).

slope: the paper's rule. Local slopes between neighbouring steps are compared with the slope
near zero; the range ends where one differs by more than `threshold` (a fraction) from it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .fit import LineFit, wls_line

# Three sigma: a noise-only false stop needs two consecutive 3-sigma misses (p ~ 7e-6 a step).
Z_SIGMA = 3.0
# Model-error allowance added to the tolerance: what a straight line may miss by without the
# sensor being nonlinear. Half a code covers the ADC's own integral nonlinearity (a 12-bit SAR
# is typically specified at +-1 lsb) and a slow bias walk between steps; a cubic term near
# the rails grows past it within a step or two.
ALLOWANCE_LSB = 0.5
DEFAULT_SLOPE_THRESHOLD = 0.05

SATURATED = "saturated"
OUTSIDE = "outside the linear range"
NO_SAMPLES = "too few samples"


@dataclass
class LinearRange:
    in_range: np.ndarray                      # bool per step: used by the fit
    excluded: dict[int, str] = field(default_factory=dict)  # position -> reason, for the rest


def _zero_core(order: list[int], x: np.ndarray) -> list[int]:
    """The steps at the smallest |stimulus| (a profile often dwells at zero twice) and the
    nearest step on each side of them, so the first line already spans both signs."""
    smallest = min(abs(x[i]) for i in order)
    core = [i for i in order if abs(x[i]) <= smallest]
    below = [i for i in order if x[i] < x[core[0]]]
    above = [i for i in order if x[i] > x[core[-1]]]
    core += below[-1:] + above[:1]
    if len(core) < 3:  # zero at one end of the sweep (a centripetal run): one more inward
        core += above[1:2] if above else below[-2:-1]
    return core


def _on_line(fit: LineFit, x: float, y: float, sigma: float, z_sigma: float,
             allowance_lsb: float) -> bool:
    at = np.array([x])
    tolerance = z_sigma * np.sqrt(sigma ** 2 + fit.prediction_variance(at)[0]) + allowance_lsb
    return bool(abs(y - fit.predict(at)[0]) <= tolerance)


def robust_linear_range(x: np.ndarray, y: np.ndarray, sigma: np.ndarray, saturated: np.ndarray,
                        usable: np.ndarray, z_sigma: float = Z_SIGMA,
                        allowance_lsb: float = ALLOWANCE_LSB) -> LinearRange:
    """x: stimulus, y: step mean [lsb], sigma: its standard error; all per step, any order."""
    x, y, sigma = (np.asarray(a, dtype=np.float64) for a in (x, y, sigma))
    n = x.size
    result = LinearRange(in_range=np.zeros(n, dtype=bool))
    for i in range(n):
        if saturated[i]:
            result.excluded[i] = SATURATED
        elif not usable[i]:
            result.excluded[i] = NO_SAMPLES
    order = [i for i in np.argsort(x, kind="stable") if usable[i] or saturated[i]]
    clean = [i for i in order if usable[i] and not saturated[i]]
    if len(clean) < 3:
        return result
    core = _zero_core(clean, x)
    result.in_range[core] = True
    members = set(core)
    # Walk the sweep outward from the core on each side, in stimulus order, saturated included.
    pos = [order.index(i) for i in core]
    sides = {+1: max(pos) + 1, -1: min(pos) - 1}
    while sides:
        for direction in list(sides):
            k = sides[direction]
            if not 0 <= k < len(order) or saturated[order[k]]:
                del sides[direction]
                continue
            fit = wls_line(x[list(members)], y[list(members)], sigma[list(members)])
            step = order[k]
            if _on_line(fit, x[step], y[step], sigma[step], z_sigma, allowance_lsb):
                members.add(step)
                sides[direction] = k + direction
                continue
            after = k + direction
            if (0 <= after < len(order) and not saturated[order[after]]
                    and _on_line(fit, x[order[after]], y[order[after]], sigma[order[after]],
                                 z_sigma, allowance_lsb)):
                residual = y[step] - fit.predict(x[step])
                result.excluded[step] = f"off the line: residual {residual:+.3g} lsb"
                members.add(order[after])
                sides[direction] = after + direction
            else:
                del sides[direction]
    _extend_against_final_line(order, members, x, y, sigma, saturated, z_sigma, allowance_lsb)
    result.in_range[list(members)] = True
    for i in range(n):
        if not result.in_range[i] and i not in result.excluded:
            result.excluded[i] = OUTSIDE
    return result


def _extend_against_final_line(order: list[int], members: set[int], x: np.ndarray,
                               y: np.ndarray, sigma: np.ndarray, saturated: np.ndarray,
                               z_sigma: float, allowance_lsb: float) -> None:
    """Growth judged each step against the line known then; re-test the first step past each
    end against the whole range's line, so the ends do not depend on the order of growth."""
    grown = True
    while grown:
        grown = False
        fit = wls_line(x[list(members)], y[list(members)], sigma[list(members)])
        positions = [order.index(i) for i in members]
        for k in (max(positions) + 1, min(positions) - 1):
            if (0 <= k < len(order) and not saturated[order[k]]
                    and _on_line(fit, x[order[k]], y[order[k]], sigma[order[k]], z_sigma,
                                 allowance_lsb)):
                members.add(order[k])
                grown = True


def slope_threshold_range(x: np.ndarray, y: np.ndarray, usable: np.ndarray,
                          threshold: float = DEFAULT_SLOPE_THRESHOLD) -> LinearRange:
    """The paper's rule; it knows nothing of saturation or of each step's noise."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    n = x.size
    result = LinearRange(in_range=np.zeros(n, dtype=bool))
    order = [i for i in np.argsort(x, kind="stable") if usable[i]]
    for i in range(n):
        if not usable[i]:
            result.excluded[i] = NO_SAMPLES
    if len(order) < 2:
        return result
    xs, ys = x[order], y[order]
    # Steps at the same stimulus (two zero dwells) give no slope: compare distinct stimuli.
    levels = np.unique(xs)
    level_y = np.array([ys[xs == level].mean() for level in levels])
    if levels.size < 2:
        return result
    slopes = np.diff(level_y) / np.diff(levels)
    centre = int(np.argmin(np.abs(levels)))
    # The slope near zero: the mean of the local slopes on either side of the zero step.
    slope0 = float(np.mean(slopes[max(centre - 1, 0):centre + 1]))
    lo = hi = centre
    while hi < slopes.size and abs(slopes[hi] - slope0) <= threshold * abs(slope0):
        hi += 1
    while lo > 0 and abs(slopes[lo - 1] - slope0) <= threshold * abs(slope0):
        lo -= 1
    inside = (xs >= levels[lo]) & (xs <= levels[hi])
    result.in_range[np.array(order)[inside]] = True
    for i in order:
        if not result.in_range[i]:
            result.excluded[i] = OUTSIDE
    return result

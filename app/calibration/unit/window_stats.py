"""The per-channel engine's step statistics, for every channel of many windows at once.

    window_statistics(windows, rails) -> (mean_lsb, var_lsb2, usable)    each (windows, channels)

The same numbers as app.calibration.step_stats (glitch_mask, then the clean samples' mean,
ddof=1 spread and standard error with the rounding term), without its per-channel,
per-window Python loop: the unit model cuts a plan into ~450 windows of 13 channels, and
that loop was ~300 ms of a 320 ms fit. Windows with the same number of samples are stacked
into one (windows, channels, samples) array, so medians, MADs and sums run once per length.
The codes are integers, so the clean sums are exact: the mean equals step_stats' to the last
bit, and the spread, from exact integer sums of squares, agrees to rounding
(tests/app/calibration/unit/test_window_stats.py).

Only what the unit model reads is computed: its saturation rule is `on a datasheet rail`
(steps.py), not step_stats' run-wide pinned/collapsed rules.
"""
from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence

import numpy as np

from ..step_stats import GLITCH_MADS, MIN_SCALE_LSB, PINNED_FRACTION, rounding_error_lsb


def _twice_median(values: np.ndarray) -> np.ndarray:
    """2 x the median along the last axis of integers, kept as integers (exact, and
    partitioning integers is ~10x faster than np.median on floats)."""
    half = values.shape[-1] // 2
    if values.shape[-1] % 2:
        middle: np.ndarray = 2 * np.partition(values, half, axis=-1)[..., half:half + 1]
        return middle
    part = np.partition(values, [half - 1, half], axis=-1)
    both: np.ndarray = part[..., half - 1:half] + part[..., half:half + 1]
    return both


def _stack_statistics(block: np.ndarray, low: np.ndarray, high: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """block (windows, channels, samples) of integer codes -> mean, squared stderr, usable."""
    twice_distance = np.abs(2 * block - _twice_median(block))
    # step_stats' rule, exactly: distance > GLITCH_MADS * max(1.4826 MAD, MIN_SCALE_LSB), here
    # on twice the distance (integers) and four times the MAD (an integer).
    scale = np.maximum(1.4826 * (_twice_median(twice_distance) / 4.0), MIN_SCALE_LSB)
    keep = twice_distance <= 2 * GLITCH_MADS * scale
    clean = np.where(keep, block, 0)
    n = keep.sum(axis=2)
    total = clean.sum(axis=2)
    # n sum(c^2) - (sum c)^2 is an exact integer (codes < 2^13, windows < 2^16 samples).
    spread_sum = n * np.einsum("ijk,ijk->ij", clean, clean) - total * total
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total / n
        spread2 = spread_sum / (n * (n - 1.0))
    std = np.where(n > 1, np.sqrt(spread2), np.nan)
    stderr = np.hypot(std / np.sqrt(np.maximum(n, 1)), rounding_error_lsb(np.nan_to_num(std)))
    stderr = np.where(n > 1, stderr, np.nan)
    mean = np.where(n > 0, mean, np.nan)
    pinned = np.count_nonzero((block <= low[:, None]) | (block >= high[:, None]), axis=2)
    on_rail = pinned >= PINNED_FRACTION * block.shape[2]
    usable = (n >= 2) & np.isfinite(stderr) & (stderr > 0) & ~on_rail
    return mean, stderr ** 2, usable


def window_statistics(windows: Sequence[np.ndarray],
                      rails: Sequence[tuple[int, int] | None]
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per window (n_i, channels) of codes and per channel its rails (None: no rail): the
    clean mean and squared standard error, and usable (two clean samples or more, a
    non-zero standard error, fewer than PINNED_FRACTION of the samples on a rail)."""
    n_channels = len(rails)
    low = np.array([r[0] if r else -np.inf for r in rails])
    high = np.array([r[1] if r else np.inf for r in rails])
    mean = np.full((len(windows), n_channels), np.nan)
    var = np.full((len(windows), n_channels), np.nan)
    usable = np.zeros((len(windows), n_channels), dtype=bool)
    by_length: dict[int, list[int]] = defaultdict(list)
    for i, codes in enumerate(windows):
        if codes.shape[0]:
            by_length[codes.shape[0]].append(i)
    for indices in by_length.values():
        # Samples on the last axis: the medians partition contiguous memory.
        block = np.stack([windows[i].T for i in indices]).astype(np.int64)
        mean[indices], var[indices], usable[indices] = _stack_statistics(block, low, high)
    return mean, var, usable

"""Step statistics: mean, spread, standard error and count of one channel in one step.

Glitch samples (a corrupted reading that still passed the packet range check) are screened with
a median/MAD rule, counted, and left out of the statistics; saturation is decided here too.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# 1.4826 * MAD estimates a Gaussian sigma. Eight of those: a genuine sample lands that far out
# about once in 1e15 draws, while a wild code is almost always further.
GLITCH_MADS = 8.0
# The MAD of quantised, quiet data can be 0; never let the glitch limit shrink below 8 lsb.
MIN_SCALE_LSB = 1.0
# A step is pinned when this share of its samples sits on the run's extreme code. A rail is
# only a rail when two or more steps are pinned on it: a quiet output's top step can sit on the
# run's highest code by itself, but two steps at different stimuli cannot share it unless the
# output has stopped following the stimulus.
PINNED_FRACTION = 0.05
PINNED_STEPS = 2
# Rails sit hundreds of codes from any output's zero; a channel whose codes never travel this
# far (a quiet cross-axis output) never reached one, however often its steps share a code.
RAIL_MIN_TRAVEL_LSB = 64
# A step whose spread collapses below this share of the run's typical spread is stuck; only
# judged when the typical spread resolves it (above twice the rounding spread).
COLLAPSED_SPREAD = 0.25
ROUNDING_STD_LSB = 12 ** -0.5
# Harmonics summed in the rounding error of a step mean: a noiseless output needs many (the
# tail after k terms is about 1 / (2 pi^2 k)), a dithered one only the first.
ROUNDING_HARMONICS = 200


@dataclass(frozen=True)
class StepStats:
    mean_lsb: float
    std_lsb: float
    stderr_lsb: float
    n: int          # samples used (glitches excluded)
    glitches: int   # samples screened out as glitches
    saturated: bool


def _median(values: np.ndarray) -> float:
    """np.median without its generality: called twice per step and channel, it is most of
    the engine's time budget (50 ms for a 51-step, 13-channel run)."""
    n = values.size
    half = n // 2
    part = np.partition(values, [half - 1, half] if n % 2 == 0 else [half])
    return float((part[half - 1] + part[half]) / 2 if n % 2 == 0 else part[half])


def glitch_mask(codes: np.ndarray) -> np.ndarray:
    """True for samples further than GLITCH_MADS robust sigmas from the step median."""
    codes = np.asarray(codes, dtype=np.float64)
    if codes.size == 0:
        return np.zeros(0, dtype=bool)
    distance = np.abs(codes - _median(codes))
    scale = max(1.4826 * _median(distance), MIN_SCALE_LSB)
    mask: np.ndarray = distance > GLITCH_MADS * scale
    return mask


def rounding_error_lsb(std_lsb: float | np.ndarray) -> np.ndarray:
    """RMS error that rounding to integer codes leaves in a step mean, however many samples.

    Noise of sigma before the ADC dithers the rounding: the mean's bias is a periodic function
    of the true mean whose k-th harmonic has amplitude exp(-2 pi^2 k^2 sigma^2) / (pi k). Over
    an unknown position within the code, its mean square is sum exp(-4 pi^2 k^2 sigma^2) /
    (2 pi^2 k^2): 1/12 for a noiseless output, negligible once sigma > 0.6 lsb. sigma is
    recovered from the codes' spread by Sheppard's correction (std^2 - 1/12). Vectorised over
    steps.
    """
    sigma2 = np.maximum(np.asarray(std_lsb, dtype=np.float64) ** 2 - 1 / 12, 0.0)[..., None]
    k = np.arange(1, ROUNDING_HARMONICS + 1)
    terms = np.exp(-4 * np.pi ** 2 * k ** 2 * sigma2) / (2 * np.pi ** 2 * k ** 2)
    return np.asarray(np.sqrt(terms.sum(axis=-1)), dtype=np.float64)


def pinned_steps(clean: list[np.ndarray]) -> list[bool]:
    """Steps pinned on a rail: the run's lowest or highest code, shared by several steps."""
    nonempty = [c for c in clean if c.size]
    pinned = [False] * len(clean)
    if not nonempty:
        return pinned
    if max(c.max() for c in nonempty) - min(c.min() for c in nonempty) < RAIL_MIN_TRAVEL_LSB:
        return pinned
    for rail in (min(c.min() for c in nonempty), max(c.max() for c in nonempty)):
        on_rail = [bool(c.size > 0 and np.count_nonzero(c == rail) >= PINNED_FRACTION * c.size)
                   for c in clean]
        if sum(on_rail) >= PINNED_STEPS:
            pinned = [p or r for p, r in zip(pinned, on_rail, strict=True)]
    return pinned


def step_statistics(codes_per_step: list[np.ndarray]) -> list[StepStats]:
    """Statistics of every step of one channel; rails and typical spread come from the run.

    A step is saturated when it is pinned on a rail, or when its spread collapses below the
    typical spread of the unpinned steps (an output stuck at a code that is not the extreme).
    The standard error adds the rounding error of the mean to the white-noise std / sqrt(n).
    """
    masks = [glitch_mask(c) for c in codes_per_step]
    clean = [np.asarray(c, dtype=np.float64)[~m]
             for c, m in zip(codes_per_step, masks, strict=True)]
    n = np.array([c.size for c in clean])
    std = np.array([c.std(ddof=1) if c.size > 1 else np.nan for c in clean])
    pinned = pinned_steps(clean)
    free = (n > 1) & ~np.array(pinned, dtype=bool)
    typical_std_lsb = float(np.median(std[free])) if free.any() else 0.0
    judge_collapse = typical_std_lsb > 2 * ROUNDING_STD_LSB
    stderr = np.hypot(std / np.sqrt(np.maximum(n, 1)), rounding_error_lsb(np.nan_to_num(std)))
    stats = []
    for i, c in enumerate(clean):
        usable = n[i] > 1
        collapsed = judge_collapse and usable and std[i] < COLLAPSED_SPREAD * typical_std_lsb
        stats.append(StepStats(mean_lsb=float(c.mean()) if n[i] else float("nan"),
                               std_lsb=float(std[i]),
                               stderr_lsb=float(stderr[i]) if usable else float("nan"),
                               n=int(n[i]), glitches=int(masks[i].sum()),
                               saturated=bool(pinned[i] or collapsed)))
    return stats

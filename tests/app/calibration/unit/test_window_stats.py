"""window_statistics gives the per-channel engine's step statistics, for all channels at once."""
from __future__ import annotations

import numpy as np

from app.calibration.datasheet import CODE_RAILS, channel_axis_family
from app.calibration.step_stats import PINNED_FRACTION, step_statistics
from app.calibration.unit.steps import _windows
from app.calibration.unit.window_stats import window_statistics


def _engine(windows: list[np.ndarray], rails) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The loop window_statistics replaces: step_statistics per channel, rails per window."""
    shape = (len(windows), len(rails))
    mean, var, usable = np.full(shape, np.nan), np.full(shape, np.nan), np.zeros(shape, bool)
    for c, rail in enumerate(rails):
        for i, stat in enumerate(step_statistics([w[:, c] for w in windows])):
            codes = windows[i][:, c]
            on_rail = rail is not None and codes.size > 0 and np.count_nonzero(
                (codes <= rail[0]) | (codes >= rail[1])) >= PINNED_FRACTION * codes.size
            mean[i, c], var[i, c] = stat.mean_lsb, stat.stderr_lsb ** 2
            usable[i, c] = (stat.n >= 2 and bool(np.isfinite(stat.stderr_lsb))
                            and stat.stderr_lsb > 0 and not on_rail)
    return mean, var, usable


def _assert_same(windows, rails):
    mean, var, usable = window_statistics(windows, rails)
    want_mean, want_var, want_usable = _engine(windows, rails)
    np.testing.assert_array_equal(mean, want_mean)        # exact: integer sums
    np.testing.assert_allclose(var, want_var, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(usable, want_usable)


def test_the_same_statistics_as_the_engine_on_a_whole_plan(plan_sim):
    for run in plan_sim.runs:
        windows = [w.codes for s in run.steps if s.t_s.size for w in _windows(s)]
        rails = [CODE_RAILS.get(channel_axis_family(c.name)[1]) for c in run.channels]
        _assert_same(windows, rails)


def test_the_same_on_glitches_rails_quiet_outputs_and_short_windows():
    rng = np.random.default_rng(5)
    rails = [(0, 4095), (-512, 511), None]
    windows = []
    for n in (1, 2, 3, 7, 200, 201, 200):
        w = np.column_stack((rng.normal(2048, 2, n), rng.normal(0, 0.8, n),
                             np.full(n, 7.0))).round().astype(np.int64)
        windows.append(w)
    windows[4][[3, 50], 0] = [4000, 12]                 # glitches, screened out
    windows[5][:30, 1] = 511                            # 15 % on the rail: not usable
    windows[6][:, 0] = 4095                             # pinned
    windows.append(np.zeros((0, 3), dtype=np.int64))    # an empty window
    _assert_same(windows, rails)
    mean, _, usable = window_statistics(windows, rails)
    assert usable[1:-1, 2].all()    # a constant code: its standard error is the rounding's
    assert not usable[0].any() and np.isnan(mean[-1]).all()
    assert abs(mean[4, 0] - 2048) < 1 and not usable[5, 1] and not usable[6, 0]

"""Every profile captured end to end over ptys, run by the interpreted program sources.

The controller is the simulator interpreting agent/programs/*.mxt; the agent's drivers read
what those programs print. Each rate step's mean code on the aligned gyro outputs must match
the truth file's noiseless model at the commanded rate (as tests/agent/test_cli.py does for
quick). quick runs at x1, the others at x10.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from agent.capture import Capture, CaptureRequest
from agent.devices.base_station import TinyOsBaseStation
from agent.devices.microlynx import MicroLynx
from agent.sim.station import SimulatedStation
from agent.sim.wimu import SensorModel, UnitTruth, kinematics
from app.contracts.orientation import Mount
from app.contracts.profiles import PROFILES, get_profile
from app.contracts.rundir import read_run_dir

RADIUS_M = 0.1
# A step whose noiseless mean lies this close to a rail (0 or 4095) is clipped by noise.
RAIL_MARGIN_LSB = 60


def capture(profile: str, time_scale: float, run_dir) -> tuple:
    station = SimulatedStation(UnitTruth.from_seed(5), time_scale=time_scale,
                               radius_m=RADIUS_M if get_profile(profile).needs_radius else 0.0)
    station.start()
    turntable = MicroLynx(station.turntable_path)
    base_station = TinyOsBaseStation(station.base_station_path)
    try:
        turntable.open()
        radius_m = RADIUS_M if get_profile(profile).needs_radius else None
        request = CaptureRequest(profile, "SN-E2E", radius_m=radius_m)
        result = Capture(turntable, base_station, request, run_dir).run()
    finally:
        turntable.close()
        base_station.close()
        station.stop()
    return result, station.truth


@pytest.mark.parametrize("profile", sorted(PROFILES))
def test_profile_captured_from_its_interpreted_program(profile, tmp_path):
    time_scale = 1.0 if profile == "quick" else 10.0
    result, truth = capture(profile, time_scale, tmp_path / "run")
    assert (result.outcome, result.reason) == ("completed", None)
    planned = get_profile(profile).steps(RADIUS_M if get_profile(profile).needs_radius else None)
    run = read_run_dir(tmp_path / "run")
    assert len(run.steps) == len(planned) == run.header["steps_total"]
    if get_profile(profile).stimulus == "azimuth":
        return  # its segments include the moves: tests/agent/test_capture.py integrates them
    model = SensorModel(truth, run.header["sample_rate_hz"], seed=0)
    mount = Mount.parse(run.header["orientation"])
    radius_m = run.header["radius_m"] or 0.0
    t0_s = run.header["first_sequence"] / run.header["sample_rate_hz"]
    checked = 0
    for step, plan in zip(run.steps, planned, strict=True):
        assert step.commanded_rate_dps == pytest.approx(plan.commanded_rate_dps, abs=1e-3)
        sim_t_s = t0_s + step.t_s
        rate = np.full(len(sim_t_s), step.commanded_rate_dps)
        omega, force, field = kinematics(mount, radius_m, 0.0, np.zeros_like(rate), rate,
                                         np.zeros_like(rate))
        expected_all = model.expected_codes(omega, force, field, truth.temperature_degC(sim_t_s))
        for range_name in ("440", "2000"):
            channel = f"gyro_{run.header['aligned_axis']}_{range_name}"
            column = run.channel_index(channel)
            expected = expected_all[:, column].mean()
            if not RAIL_MARGIN_LSB < expected < 4095 - RAIL_MARGIN_LSB:
                continue
            codes = step.codes[:, column]
            stderr_lsb = codes.std(ddof=1) / math.sqrt(len(codes))
            walk_lsb = truth.channels[channel].bias_walk_lsb_per_rts * math.sqrt(sim_t_s[-1])
            tolerance_lsb = 4 * math.hypot(stderr_lsb, walk_lsb)
            assert abs(codes.mean() - expected) < tolerance_lsb, (
                profile, step.index, channel, codes.mean(), expected)
            checked += 1
    assert checked >= len(planned)

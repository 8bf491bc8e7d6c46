"""The step capture against the simulated station over real ptys, with the real drivers."""
from __future__ import annotations

import json
import math
import threading
from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from agent.capture import Capture, CaptureRequest, validate_request
from agent.devices.base_station import TinyOsBaseStation
from agent.devices.microlynx import MicroLynx
from agent.sim.station import SimulatedStation
from agent.sim.wimu import UnitTruth
from app.contracts.channels import CHANNELS
from app.contracts.profiles import get_profile
from app.contracts.rundir import read_run_dir

# High enough that a run takes about a second, low enough that a loaded machine's scheduling
# delays (a few ms of wall time) stay well inside the settle time in simulated seconds.
TIME_SCALE = 10.0
SAMPLE_RATE_HZ = 200.0


class Bench:
    """A started SimulatedStation with both drivers open on its ptys."""

    def __init__(self, time_scale: float = TIME_SCALE, **station_options) -> None:
        self.station = SimulatedStation(UnitTruth.from_seed(11), time_scale=time_scale,
                                        sample_rate_hz=SAMPLE_RATE_HZ, **station_options).start()
        self.turntable = MicroLynx(self.station.turntable_path)  # default time-out: hosts get busy
        self.turntable.open()
        self.base_station = TinyOsBaseStation(self.station.base_station_path)

    def capture(self, run_dir: Path, profile: str = "quick", **options) -> Capture:
        request_options = {k: options.pop(k) for k in ("orientation", "radius_m", "settle_s")
                           if k in options}
        request = CaptureRequest(profile, "SN-TEST-1", operator="tester", station="bench-1",
                                 **request_options)
        return Capture(self.turntable, self.base_station, request, run_dir,
                       sample_rate_hz=SAMPLE_RATE_HZ, **options)

    def table_comes_to_rest(self) -> bool:
        """Motion truth: the table's plan ends at rest (it was commanded to stop)."""
        motion = self.station.motion
        end_s = max(motion.arrival_s(), self.station.clock.now_s()) + motion.settle_time_s
        return abs(motion.state_at(end_s + 1.0).rate_dps) < 1e-6

    def close(self) -> None:
        self.turntable.close()
        self.base_station.close()
        self.station.stop()


@pytest.fixture
def bench():
    rig = Bench()
    yield rig
    rig.close()


def run_until_step(capture: Capture, step_index: int, fault) -> tuple:
    """Run the capture on a thread; call fault() once step `step_index` is on disk."""
    reached = threading.Event()
    capture.on_step = lambda step: reached.set() if step.index >= step_index else None
    result = {}
    worker = threading.Thread(target=lambda: result.update(r=capture.run()))
    worker.start()
    assert reached.wait(30), "the capture never reached the step"
    fault()
    worker.join(30)
    assert not worker.is_alive(), "the capture did not end after the fault"
    return result["r"]


# -- a complete quick run, examined from several sides -------------------------------------

@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    rig = Bench()
    statuses = []
    steps = []
    run_dir = tmp_path_factory.mktemp("quick") / "run"
    try:
        capture = rig.capture(run_dir, on_status=statuses.append, on_step=steps.append)
        result = capture.run()
        # Motion truth: every ramp of the run, as (start_s, end_s) in simulated time.
        end_s = rig.station.clock.now_s()
        grid_s = np.arange(0.0, end_s, 0.001)
        ramping = np.array([rig.station.motion.is_accelerating(t) for t in grid_s])
        edges = np.flatnonzero(np.diff(ramping.astype(int)))
        starts = grid_s[edges[ramping[edges + 1]] + 1]
        ends = grid_s[edges[~ramping[edges + 1]] + 1]
        yield {"result": result, "statuses": statuses, "steps": steps, "run_dir": run_dir,
               "ramps": (starts, ends), "motion": rig.station.motion, "truth": rig.station.truth,
               "rest_after": rig.table_comes_to_rest()}
    finally:
        rig.close()


def test_quick_run_completes_with_every_step(quick_run):
    result = quick_run["result"]
    planned = get_profile("quick").steps()
    assert result.outcome == "completed" and result.reason is None
    assert result.steps == len(planned)
    assert [s.commanded_rate_dps for s in quick_run["steps"]] == [
        p.commanded_rate_dps for p in planned]
    assert all(len(s.t_s) > 0.5 * p.dwell_s * SAMPLE_RATE_HZ
               for s, p in zip(quick_run["steps"], planned, strict=True))
    # A loaded machine may make the simulator skip samples (counted "lost"); nothing else.
    assert result.counts.accepted > 0 and set(result.counts.rejected) <= {"lost"}
    assert quick_run["rest_after"]


def test_no_sample_while_the_table_accelerates_or_settles(quick_run):
    """Each sample's simulated time is checked against the motion's own ramps."""
    header = json.loads((quick_run["run_dir"] / "run.json").read_text())
    settle_s = header["settle_s"]
    # The WIMU's sample k is taken at k / rate simulated seconds (agent/sim/base_station.py).
    t0_s = header["first_sequence"] / SAMPLE_RATE_HZ
    ramp_starts, ramp_ends = quick_run["ramps"]
    motion = quick_run["motion"]
    # Burst jitter may move a window edge by a few ms of wall time: allowed for, in sim s.
    tolerance_s = 0.1
    for step in quick_run["steps"]:
        sim_t = t0_s + step.t_s
        assert not any(motion.is_accelerating(t) for t in sim_t)
        last_ramp_end = np.array([ramp_ends[ramp_ends <= t].max(initial=0.0) for t in sim_t])
        next_ramp_start = np.array([ramp_starts[ramp_starts > t].min(initial=np.inf)
                                    for t in sim_t])
        if step.index > 0:  # step 0 starts at rest: nothing to settle from
            assert (sim_t - last_ramp_end).min() >= settle_s - tolerance_s
        assert (next_ramp_start - sim_t).min() >= settle_s - tolerance_s
        _, true_rate, _ = motion.states(sim_t)
        envelope_dps = motion.settle_amplitude_dps * math.exp(
            -(settle_s - tolerance_s) / motion.settle_tau_s)
        assert np.abs(true_rate - step.commanded_rate_dps).max() <= (
            motion.ripple_dps + envelope_dps + 1e-9)
        # The rate beside each sample is the controller's report, near the commanded rate.
        assert np.abs(step.table_rate_dps - step.commanded_rate_dps).max() < 1.0


def test_run_directory_matches_the_format(quick_run):
    run = read_run_dir(quick_run["run_dir"])
    header = run.header
    assert header["format"] == "wimucal-run/1"
    assert header["device_serial"] == "SN-TEST-1"
    assert header["device_model"] == "tyndall-imu-v3"
    assert header["stimulus"] == "rate"
    assert header["radius_m"] is None and header["centripetal_sign"] is None
    assert header["sample_rate_hz"] == SAMPLE_RATE_HZ
    assert header["channels"] == [{"name": n, "kind": k, "unit": u} for n, k, u in CHANNELS]
    assert (header["orientation"], header["aligned_axis"], header["aligned_sign"]) == (
        "+z,+x", "z", 1)
    assert (header["profile"], header["station"], header["operator"]) == (
        "quick", "bench-1", "tester")
    assert header["outcome"] == "completed" and header["reason"] is None
    assert datetime.fromisoformat(header["finished_at"]) >= datetime.fromisoformat(
        header["started_at"])
    assert header["software_version"] and header["run_id"]
    assert header["unit_id"] == quick_run["truth"].unit_id
    assert header["packets"]["accepted"] == quick_run["result"].counts.accepted
    assert [s["file"] for s in header["steps"]] == [
        f"step_{i:03d}.csv" for i in range(len(header["steps"]))]
    lines = (quick_run["run_dir"] / "step_001.csv").read_text().splitlines()
    assert lines[0] == "t_s,table_rate_dps," + ",".join(n for n, _, _ in CHANNELS)
    for data, captured in zip(run.steps, quick_run["steps"], strict=True):
        assert data.index == captured.index
        assert data.codes.shape == (len(captured.t_s), len(CHANNELS))
        np.testing.assert_array_equal(data.codes, captured.codes)
        np.testing.assert_allclose(data.t_s, captured.t_s, atol=1e-6)
        assert np.all(np.diff(data.t_s) > 0)
    assert not list(quick_run["run_dir"].glob("*.tmp"))


def test_status_stream_is_throttled_and_ends_with_a_final_message(quick_run):
    statuses = quick_run["statuses"]
    final = statuses[-1]
    assert final["final"] is True and final["outcome"] == "completed"
    assert not any(s.get("final") for s in statuses[:-1])
    keys = {"table_rate_dps", "accelerating", "step_index", "steps_total", "estop", "state",
            "packets_accepted", "packets_rejected", "elapsed_s"}
    assert all(keys <= s.keys() for s in statuses)
    gaps_s = np.diff([s["elapsed_s"] for s in statuses[:-1]])
    assert gaps_s.min() >= 0.15
    assert final["steps_total"] == len(get_profile("quick").steps())


# -- how runs end ----------------------------------------------------------------------------

def test_estop_mid_run_aborts_and_keeps_the_steps(bench, tmp_path):
    result = run_until_step(bench.capture(tmp_path / "run"), 2, bench.station.press_estop)
    assert (result.outcome, result.reason) == ("aborted", "e-stop pressed")
    header = read_run_dir(tmp_path / "run").header
    assert (header["outcome"], header["reason"]) == ("aborted", "e-stop pressed")
    assert header["finished_at"] is not None
    assert len(header["steps"]) == result.steps >= 3
    assert bench.table_comes_to_rest()


def test_abort_stops_the_table_and_keeps_the_steps(bench, tmp_path):
    capture = bench.capture(tmp_path / "run")
    result = run_until_step(capture, 1, lambda: capture.abort("operator pressed stop"))
    assert (result.outcome, result.reason) == ("aborted", "operator pressed stop")
    assert len(read_run_dir(tmp_path / "run").steps) == result.steps >= 2
    assert bench.table_comes_to_rest()


def test_unplugged_base_station_mid_step_is_an_error(bench, tmp_path):
    result = run_until_step(bench.capture(tmp_path / "run"), 1,
                            bench.station.unplug_base_station)
    assert result.outcome == "error"
    assert result.reason.startswith("base station unplugged")
    assert len(read_run_dir(tmp_path / "run").steps) == result.steps >= 2
    assert bench.table_comes_to_rest()


def test_unplugged_turntable_is_an_error(bench, tmp_path):
    result = run_until_step(bench.capture(tmp_path / "run"), 1, bench.station.unplug_turntable)
    assert result.outcome == "error"
    assert result.reason.startswith("turntable unplugged")
    assert read_run_dir(tmp_path / "run").header["reason"] == result.reason


def test_garbled_controller_is_an_error(bench, tmp_path):
    capture = bench.capture(tmp_path / "run", status_timeout_s=0.5)
    result = run_until_step(capture, 1, lambda: bench.station.garble_turntable(1.0))
    assert result.outcome == "error"
    assert "garbled" in result.reason
    assert len(read_run_dir(tmp_path / "run").steps) == result.steps >= 2
    # Only the controller's output is garbled: it still heard ESC and SSTP.
    assert bench.table_comes_to_rest()


def test_silent_controller_is_an_error(bench, tmp_path):
    capture = bench.capture(tmp_path / "run", status_timeout_s=0.5)
    result = run_until_step(capture, 1, lambda: bench.station.silence_turntable(True))
    assert result.outcome == "error"
    assert "silent" in result.reason
    header = read_run_dir(tmp_path / "run").header
    assert (header["outcome"], header["reason"]) == ("error", result.reason)
    assert len(header["steps"]) == result.steps >= 2
    # A silent controller hears nothing either, so its stop cannot be checked here.


def test_base_station_falling_silent_mid_run_is_an_error(bench, tmp_path):
    capture = bench.capture(tmp_path / "run", sample_timeout_s=0.5)
    result = run_until_step(capture, 1, lambda: bench.station.silence_base_station(True))
    assert result.outcome == "error"
    assert result.reason.startswith(
        f"base station sent no samples of unit {bench.station.truth.unit_id} for 0.5 s")
    header = read_run_dir(tmp_path / "run").header
    assert (header["outcome"], header["reason"]) == ("error", result.reason)
    assert len(header["steps"]) == result.steps >= 2
    assert bench.table_comes_to_rest()


def test_base_station_silent_from_the_start_is_an_error(bench, tmp_path):
    bench.station.silence_base_station(True)
    result = bench.capture(tmp_path / "run", sample_timeout_s=0.5).run()
    assert (result.outcome, result.reason) == (
        "error", "base station sent no samples for 0.5 s (expected 200 per second; check "
                 "that the WIMU is on and in range)")
    assert read_run_dir(tmp_path / "run").header["unit_id"] is None
    assert bench.table_comes_to_rest()


def test_a_second_unit_in_range_is_rejected_not_mixed_in(bench, tmp_path):
    other_unit_id = (bench.station.truth.unit_id + 1) % 65536
    bench.station.set_other_unit(other_unit_id)
    result = bench.capture(tmp_path / "run").run()
    assert result.outcome == "completed", result.reason
    run = read_run_dir(tmp_path / "run")
    assert run.header["unit_id"] == bench.station.truth.unit_id
    rejected = run.header["packets"]["rejected"]
    assert rejected["other_unit"] > 0 and set(rejected) == {"other_unit"}
    # The second unit lies still: none of its zero-rate codes sit in the -300 deg/s step.
    column = run.channel_index("gyro_z_440")
    still_lsb = bench.station.truth.channels["gyro_z_440"].offset_lsb
    fast = next(step for step in run.steps if step.index == 1)
    assert np.abs(fast.codes[:, column] - still_lsb).min() > 500
    # Its samples are not ours either: every step's WIMU time advances one sample at a time.
    assert all(np.allclose(np.diff(step.t_s), 1 / SAMPLE_RATE_HZ) for step in run.steps)


# -- the other stimuli -----------------------------------------------------------------------

def test_acctst_sets_the_radius_before_it_starts(tmp_path):
    rig = Bench(time_scale=20.0, orientation="+z,+x", radius_m=0.05)
    try:
        capture = rig.capture(tmp_path / "run", profile="acctst", orientation="+z,-y",
                              radius_m=0.05)
        result = run_until_step(capture, 1, capture.abort)
        assert result.outcome == "aborted"
        assert float(rig.turntable.print_value("RADIUS")) == pytest.approx(0.05)
        header = read_run_dir(tmp_path / "run").header
        assert (header["stimulus"], header["radius_m"]) == ("centripetal", 0.05)
        assert (header["aligned_axis"], header["centripetal_sign"]) == ("y", -1)
        planned = get_profile("acctst").steps(0.05)
        assert header["steps"][1]["commanded_rate_dps"] == pytest.approx(
            planned[1].commanded_rate_dps, abs=1e-3)
    finally:
        rig.close()


def test_azimuth_records_every_sample_in_one_segment_per_stop(tmp_path):
    # Each segment is cut mid-pause, so the cut may err by 1 s of table time (half the 2 s
    # stop) before the angle moves. At x20 that was 50 ms of wall clock, which a loaded CI host
    # once exceeded (251 degrees for 360); x10 (TIME_SCALE) gives 100 ms. Hardware runs at
    # x1: a 1 s margin. (Angles off on a starved host were also the simulator's: a move could
    # start inside samples already taken, see TableMotion.sample.)
    rig = Bench()
    try:
        result = rig.capture(tmp_path / "run", profile="azimuth").run()
        truth = rig.station.truth
    finally:
        rig.close()
    assert result.outcome == "completed"
    run = read_run_dir(tmp_path / "run")
    planned = get_profile("azimuth").steps()
    assert run.header["stimulus"] == "azimuth"
    assert [s["stop_angle_deg"] for s in run.header["steps"]] == [
        p.stop_angle_deg for p in planned]
    t_s = np.concatenate([s.t_s for s in run.steps])
    # Continuous: the segments tile the record with no sample missing or doubled.
    np.testing.assert_allclose(np.diff(t_s), 1 / SAMPLE_RATE_HZ, atol=1e-6)
    # The paper's validation: integrate the calibrated gyro through the known stops.
    gyro = truth.channels["gyro_z_440"]
    angle_deg = 0.0
    for step, plan in zip(run.steps, planned, strict=True):
        rate_dps = (step.codes[:, run.channel_index("gyro_z_440")] - gyro.offset_lsb) / (
            gyro.sensitivity_lsb_per_unit)
        angle_deg += rate_dps.sum() / SAMPLE_RATE_HZ
        assert angle_deg == pytest.approx(plan.stop_angle_deg, abs=5.0)


# -- requests --------------------------------------------------------------------------------

@pytest.mark.parametrize("request_options, expected", [
    ({"profile": "gyrtst3"}, "unknown profile 'gyrtst3'; expected one of"),
    ({"profile": "quick", "device_serial": " "}, "device_serial is empty"),
    ({"profile": "acctst"}, "needs the mounting radius"),
    ({"profile": "acctst", "radius_m": -0.1}, "needs the mounting radius"),
    ({"profile": "quick", "orientation": "up"}, "expected a sign and an axis"),
    ({"profile": "quick", "settle_s": -1.0}, "settle_s must be"),
])
def test_bad_requests_say_what_was_expected(request_options, expected):
    options = {"device_serial": "SN1", **request_options}
    with pytest.raises(ValueError, match=expected):
        validate_request(CaptureRequest(**options))

"""The engine in a worker process: the results the caller's thread would compute, the
engine's refusals as they are, and a worker that dies costs no analysis."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from app.calibration.engine import CalibrationError, calibrate_run
from app.contracts.rundir import Channel, RunData, StepData
from app.services import engine_pool
from tests.fixtures.run_data import QUICK_RATES_DPS, quick_header, quick_step
from tests.processes import wait_until

PROJECT_ROOT = Path(__file__).resolve().parents[3]
# A worker looks for its server every engine_pool.PARENT_POLL_S (1 s); a loaded machine is slow.
WORKER_EXIT_TIMEOUT_S = 15.0


def _quick_run() -> RunData:
    header = quick_header("WIMU-0001")
    steps = [StepData(index=s["index"], commanded_rate_dps=s["commanded_rate_dps"],
                      t_s=s["t_s"], table_rate_dps=s["table_rate_dps"], codes=s["codes"])
             for s in (quick_step(i) for i in range(len(QUICK_RATES_DPS)))]
    header["steps"] = [{"index": s.index, "commanded_rate_dps": s.commanded_rate_dps}
                       for s in steps]
    return RunData(path=Path("run-1"), header=header,
                   channels=[Channel(c["name"], c["kind"], c["unit"])
                             for c in header["channels"]], steps=steps)


@pytest.fixture
def pool():
    engine_pool.start(1)
    yield
    engine_pool.stop()


def _records(calibrations) -> list[dict]:
    return [c.to_dict() for c in calibrations]  # NaN-free, so two computations compare equal


def _worker_pids() -> list[int]:
    assert engine_pool._pool is not None, "no pool is running"
    return list(engine_pool._pool._processes)


def test_a_worker_computes_what_the_callers_thread_would(pool):
    run = _quick_run()
    in_worker = engine_pool.calibrate(run, method="robust", threshold=None)
    assert _worker_pids() and os.getpid() not in _worker_pids()
    assert in_worker and _records(in_worker) == _records(
        calibrate_run(run, method="robust", threshold=None))
    with pytest.raises(CalibrationError, match="method 'nope'"):
        engine_pool.calibrate(run, method="nope", threshold=None)


def test_a_dead_worker_costs_no_analysis_and_the_next_one_gets_a_new_worker(pool, caplog):
    run = _quick_run()
    expected = _records(engine_pool.calibrate(run, method="robust", threshold=None))
    dead = _worker_pids()
    for pid in dead:
        os.kill(pid, signal.SIGKILL)
    assert _records(engine_pool.calibrate(run, method="robust", threshold=None)) == expected
    assert "worker process died" in caplog.text
    assert _records(engine_pool.calibrate(run, method="robust", threshold=None)) == expected
    assert set(_worker_pids()).isdisjoint(dead)


def test_without_a_pool_the_engine_runs_in_the_callers_thread():
    engine_pool.stop()
    assert engine_pool.calibrate(_quick_run(), method="robust", threshold=None)
    assert engine_pool._pool is None


def _running(pid: int) -> bool:
    """The process exists and is not a zombie (this container's init may not reap orphans)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_worker_exits_when_its_server_is_killed(tmp_path):
    server = tmp_path / "server.py"
    server.write_text(textwrap.dedent("""
        import os, signal
        from app.services import engine_pool
        from tests.app.services.test_engine_pool import _quick_run
        if __name__ == "__main__":
            engine_pool.start(1)
            engine_pool.calibrate(_quick_run(), method="robust", threshold=None)
            print(*engine_pool._pool._processes, flush=True)
            os.kill(os.getpid(), signal.SIGKILL)  # as a crash: the pool is never shut down
    """))
    output = tmp_path / "server.out"
    with output.open("w") as out:  # a file, not a pipe: a worker left behind would hold a pipe
        killed = subprocess.run([sys.executable, str(server)], stdout=out,
                                stderr=subprocess.STDOUT, timeout=120,
                                env={**os.environ, "PYTHONPATH": str(PROJECT_ROOT)})
    assert killed.returncode == -signal.SIGKILL, output.read_text()
    worker = int(output.read_text().split()[0])
    wait_until(lambda: not _running(worker), WORKER_EXIT_TIMEOUT_S,
               f"the worker {worker} of a killed server to exit")

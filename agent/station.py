"""The station agent: one turntable PC's worker, run by the server over the link.

It dials out (lab PCs sit behind firewalls), and on a `start` opens the turntable controller
and base station by their port URLs, runs one Capture in a worker thread into
DATA_DIR/runs/run-<id>/, and forwards the capture's status (throttled, unspooled) and its
steps and end (spooled, acknowledged) through the link. One run at a time: a second start is
refused with a run_finished "error" saying which run is busy. Teardown always runs: the table
is told to stop and both ports are closed, whatever ended the run.

DATA_DIR/reported/run-<id> is the run's ledger: a line for "started", each step index and
"finished", once that message is in the spool. On start, a run whose ledger has no "finished" is
one the previous agent process never reported (it was killed): one still capturing (no outcome
in run.json) has its table stopped and is ended "error"; one whose capture had ended is reported
with its own outcome. A step on disk that never reached the spool (killed between the two
writes) is sent from its CSV; steps held in the spool are resent by the link as usual. So a run
is finished once, and no step on disk is left unsent.

About 330 lines: the run's worker and the restart recovery share the ledger and the run
directory's layout, and splitting them would put the "reported once" rule in two places.
"""
from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from agent.capture import Capture, CapturedStep, CaptureRequest
from agent.devices.base_station import TinyOsBaseStation
from agent.devices.interfaces import BaseStationReader, DeviceError, TurntableController
from agent.devices.microlynx import MicroLynx
from agent.link import Link
from agent.spool import Spool
from app.contracts.protocol import (
    Abort,
    RunFinished,
    RunStarted,
    Samples,
    Start,
    Status,
    StepMessage,
)
from app.contracts.rundir import RunDirError, read_run_dir, write_header
from app.contracts.version import software_version

log = logging.getLogger(__name__)

_STATUS_FIELDS = frozenset(Status.model_fields) - {"type", "run_id"}
RESTART_REASON = "agent restarted mid-run; the table was stopped"



class _ActiveRun:
    """The run being captured: its id, its capture once built, and an early abort."""

    def __init__(self, command: Start, run_dir: Path) -> None:
        self.command = command
        self.run_dir = run_dir
        self.capture: Capture | None = None
        self.abort_reason: str | None = None
        self.started_sent = False


class StationAgent:
    def __init__(self, server_url: str, token: str, turntable_url: str,
                 base_station_url: str, data_dir: Path, station_name: str | None = None, *,
                 turntable_factory: Callable[[], TurntableController] | None = None,
                 base_station_factory: Callable[[], BaseStationReader] | None = None,
                 **link_options) -> None:
        """The factories make an unopened driver for each run (default: MicroLynx on
        turntable_url, TinyOsBaseStation on base_station_url): another dialect, or a device
        in-process, is a factory."""
        self.turntable_url = turntable_url
        self.base_station_url = base_station_url
        self._new_turntable = turntable_factory or (lambda: MicroLynx(turntable_url))
        self._new_base_station = base_station_factory or (
            lambda: TinyOsBaseStation(base_station_url))
        self.data_dir = Path(data_dir)
        self.runs_dir = self.data_dir / "runs"
        self.reported_dir = self.data_dir / "reported"
        self.station_name = station_name
        self._lock = threading.Lock()
        self._active: _ActiveRun | None = None
        self._worker: threading.Thread | None = None
        self.link = Link(server_url, token, Spool(self.data_dir / "spool"),
                         on_command=self._on_command, station_name=station_name,
                         software_version=software_version(),
                         active_run_id=self.active_run_id, **link_options)

    def active_run_id(self) -> int | None:
        with self._lock:
            return self._active.command.run_id if self._active else None

    def start(self) -> None:
        # Before the first connection, so the hello already lists the recovered runs' ends.
        self._recover_unreported_runs()
        self.link.start()

    # -- runs a killed agent left unreported -----------------------------------------------

    def _ledger(self, run_id: int) -> Path:
        return self.reported_dir / f"run-{run_id}"

    def _record_reported(self, run_id: int, subject: int | str) -> None:
        """Append `subject` to the run's ledger, durably: it is in the spool."""
        self.reported_dir.mkdir(parents=True, exist_ok=True)
        with open(self._ledger(run_id), "a", encoding="utf-8") as fh:
            fh.write(f"{subject}\n")
            fh.flush()
            os.fsync(fh.fileno())

    def _reported(self, run_id: int) -> set[str]:
        try:
            text = self._ledger(run_id).read_text(encoding="utf-8")
        except FileNotFoundError:
            return set()
        return set(text.split("\n")[:-1])  # a line cut short by a crash was never recorded

    def _recover_unreported_runs(self) -> None:
        unreported = []
        for run_dir in sorted(self.runs_dir.glob("run-*")):
            run_id = int(run_dir.name.removeprefix("run-"))
            header = self._read_header(run_dir)
            if header is None or "finished" in self._reported(run_id):
                continue
            if header.get("outcome") is not None and not self._ledger(run_id).exists():
                # An ended run without any ledger predates the ledger: its agent reported it.
                continue
            if self.link.spool.holds(run_id, "finished"):
                # Killed between spooling the end and recording it: it is reported.
                self._record_reported(run_id, "finished")
                continue
            unreported.append((run_id, run_dir, header))
        if any(header.get("outcome") is None for _, _, header in unreported):
            self._stop_table()
        for run_id, run_dir, header in unreported:
            if header.get("outcome") is None:
                header.update(outcome="error", reason=RESTART_REASON,
                              finished_at=datetime.now(UTC)
                              .isoformat(timespec="milliseconds"))
                write_header(run_dir, header)
            log.warning("run %s was left unreported by a previous agent: reporting it %s%s",
                        run_id, header["outcome"],
                        f": {header['reason']}" if header.get("reason") else "")
            if "started" not in self._reported(run_id) and not self.link.spool.holds(run_id,
                                                                                   "started"):
                # Killed before run_started reached the spool: the server stores no step
                # before it (docs/agent-protocol.md), so it goes first, from run.json.
                self.link.send(RunStarted(run_id=run_id, header=header))
                self._record_reported(run_id, "started")
            self._send_unspooled_steps(run_id, run_dir, header)
            # The header travels with the end too: the final one, with the packet counts.
            self._report_finished(run_id, header["outcome"], header.get("reason") or "",
                                  len(header.get("steps", [])), header)

    def _send_unspooled_steps(self, run_id: int, run_dir: Path, header: dict) -> None:
        reported = self._reported(run_id)
        missing = {entry["index"] for entry in header.get("steps", [])
                   if str(entry["index"]) not in reported
                   and not self.link.spool.holds(run_id, entry["index"])}
        if not missing:
            return
        try:
            run = read_run_dir(run_dir)
        except RunDirError as exc:
            log.error("run %s: steps %s never reached the spool and cannot be read: %s",
                      run_id, sorted(missing), exc)
            return
        entries = {entry["index"]: entry for entry in header["steps"]}
        for step in run.steps:
            if step.index in missing:
                log.warning("run %s: step %d never reached the spool; sending it from disk",
                            run_id, step.index)
                self._send_step(run_id, step.index, step.commanded_rate_dps, step.t_s,
                                step.table_rate_dps, step.codes, entries[step.index])

    def _stop_table(self) -> None:
        """Command the table to stop (open() itself aborts a running program); an absent or
        unplugged controller cannot be turning the table under our program, so it is logged."""
        turntable = self._new_turntable()
        try:
            turntable.open()
            turntable.stop()
        except DeviceError as exc:
            log.warning("could not stop the turntable of an interrupted run: %s", exc)
        finally:
            turntable.close()

    def stop(self, reason: str = "agent stopping", flush_timeout_s: float = 5.0) -> None:
        """Abort any run (teardown runs), give the link a moment to upload, then stop it."""
        with self._lock:
            active, worker = self._active, self._worker
        if active is not None:
            self._abort(active, reason)
        if worker is not None:
            worker.join()
        if self.link.online.is_set():
            # What is not acknowledged by then stays in the spool for the next start.
            self._wait_spool_empty(flush_timeout_s)
        self.link.stop()

    def _wait_spool_empty(self, timeout_s: float) -> None:
        deadline_s = time.monotonic() + timeout_s
        while len(self.link.spool) and time.monotonic() < deadline_s:
            time.sleep(0.05)

    # -- commands from the server ----------------------------------------------------------

    def _on_command(self, command: Start | Abort) -> None:
        if isinstance(command, Abort):
            with self._lock:
                active = self._active
            if active is not None and active.command.run_id == command.run_id:
                self._abort(active, command.reason or "aborted from the server")
            else:
                log.warning("abort for run %s ignored: it is not running here", command.run_id)
            return
        with self._lock:
            busy = self._active
            if busy is None:
                self._active = _ActiveRun(command, self.runs_dir / f"run-{command.run_id}")
                self._worker = threading.Thread(target=self._run, args=(self._active,),
                                                name=f"run-{command.run_id}", daemon=True)
                self._worker.start()
                return
        self.link.send(RunFinished(run_id=command.run_id, outcome="error", steps_total=0,
                                   reason=f"refused: station is busy with run "
                                          f"{busy.command.run_id}"))

    def _abort(self, active: _ActiveRun, reason: str) -> None:
        with self._lock:
            active.abort_reason = active.abort_reason or reason
            capture = active.capture
        if capture is not None:
            capture.abort(reason)

    # -- one run, in the worker thread -----------------------------------------------------

    def _run(self, active: _ActiveRun) -> None:
        command = active.command
        turntable = base_station = None
        outcome, reason, steps = "error", "capture failed", 0
        try:
            turntable = self._new_turntable()
            log.info("run %s: turntable %s", command.run_id, turntable.open())
            base_station = self._new_base_station()
            request = CaptureRequest(profile=command.profile, device_serial=command.device_serial,
                                     orientation=command.orientation, radius_m=command.radius_m,
                                     operator=command.operator, station=self.station_name
                                     or self.link.station or "", run_id=str(command.run_id))
            capture = Capture(turntable, base_station, request, active.run_dir,
                              on_status=lambda status: self._on_status(active, status),
                              on_step=lambda step: self._on_step(active, step))
            with self._lock:
                active.capture = capture
                early_abort = active.abort_reason
            if early_abort is not None:
                outcome, reason = "aborted", early_abort
            else:
                result = capture.run()
                outcome, reason, steps = result.outcome, result.reason or "", result.steps
        except (DeviceError, ValueError) as exc:
            reason = str(exc)
        except Exception as exc:  # noqa: BLE001 - any failure must still end the run on the server
            log.exception("run %s failed", command.run_id)
            reason = f"agent failure: {exc.__class__.__name__}: {exc}"
        finally:
            # Teardown always runs: the table first (safety), then the ports.
            if turntable is not None:
                turntable.stop()
                turntable.close()
            if base_station is not None:
                base_station.close()
            self._finish(active, outcome, reason, steps)

    @staticmethod
    def _read_header(run_dir: Path) -> dict | None:
        try:
            return json.loads((run_dir / "run.json").read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None

    def _header(self, active: _ActiveRun) -> dict | None:
        return self._read_header(active.run_dir)

    def _send_started(self, active: _ActiveRun) -> None:
        # The capture writes run.json before its first status or step; it is the header.
        if not active.started_sent:
            header = self._header(active)
            if header is not None:
                self.link.send(RunStarted(run_id=active.command.run_id, header=header))
                self._record_reported(active.command.run_id, "started")
                active.started_sent = True

    def _on_status(self, active: _ActiveRun, status: dict) -> None:
        self._send_started(active)
        self.link.send_status(Status(run_id=active.command.run_id,
                                     **{k: v for k, v in status.items() if k in _STATUS_FIELDS}))

    def _on_step(self, active: _ActiveRun, step: CapturedStep) -> None:
        self._send_started(active)
        # The step's own fields in run.json (e.g. the azimuth stop angle) travel as `extra`.
        entry: dict[str, Any] = next((s for s in (self._header(active) or {}).get("steps", [])
                      if s.get("index") == step.index), {})
        self._send_step(active.command.run_id, step.index, step.commanded_rate_dps, step.t_s,
                        step.table_rate_dps, step.codes, entry)

    def _send_step(self, run_id: int, index: int, commanded_rate_dps: float, t_s, table_rate_dps,
                   codes, entry: dict) -> None:
        """Spool one step, its run.json `entry`'s other fields as `extra`, and ledger it."""
        extra = {k: v for k, v in entry.items() if k not in ("index", "commanded_rate_dps")}
        if len(t_s) == 0:
            # A step closed before any sample was accepted (an e-stop at its start, say): the
            # server refuses an empty step for good, so it stays in the run directory only.
            log.info("run %s step %s holds no samples; kept on disk, not sent", run_id, index)
            self._record_reported(run_id, index)
            return
        self.link.send(StepMessage(
            run_id=run_id, index=index, commanded_rate_dps=commanded_rate_dps,
            samples=Samples.from_arrays(t_s, table_rate_dps, codes), extra=extra))
        self._record_reported(run_id, index)

    def _finish(self, active: _ActiveRun, outcome: str, reason: str, steps: int) -> None:
        self._send_started(active)
        self._report_finished(active.command.run_id, outcome, reason, steps,
                              self._header(active) if active.started_sent else None)
        log.info("run %s %s%s (%d steps)", active.command.run_id, outcome,
                 f": {reason}" if reason else "", steps)
        with self._lock:
            self._active = None
        self.link.send_status(Status(state="idle"))

    def _report_finished(self, run_id: int, outcome: str, reason: str, steps: int,
                         header: dict | None) -> None:
        """Spool the run's end, then record that it is reported, so a restart never ends the
        run a second time."""
        self.link.send(RunFinished.model_validate(
            {"run_id": run_id, "outcome": outcome, "reason": reason[:2000],
             "steps_total": steps, "header": header}))
        self._record_reported(run_id, "finished")

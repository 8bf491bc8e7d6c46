"""A hypothesis state machine drives the hub (the real app, its /agent/ws, both databases) with
random sequences of valid and invalid messages from two agents, and checks after each message:
no stored step outside its run's plan, none before its run's start, headers unchanged once
stored, every refusal names its message, and nothing valid is lost (a valid message is acked,
and what was acked is stored).

The model of what is valid is the documented rule set (docs/agent-protocol.md, "Refusals"),
kept here independently of app/services/ingest.py.
"""
from __future__ import annotations

import itertools
import json

from hypothesis import HealthCheck, Phase, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, rule
from sqlalchemy import select

from app.contracts.protocol import (
    PROTOCOL_VERSION,
    Hello,
    RunFinished,
    RunStarted,
    Samples,
    StepMessage,
)
from app.models import Run, Step
from app.services import profiles, runs, stations
from tests.fixtures.run_data import quick_header, quick_step

PLANNED_STEPS = 8  # the quick profile
_names = itertools.count()
# Step payload variants: two different valid payloads, and three that can never be stored.
# Valid ones weighted up so that runs fill.
STEP_VARIANTS = ("seed0", "seed0", "seed0", "seed1", "empty", "backwards", "miscounted")
HEADER_VARIANTS = ("valid", "valid", "valid", "other_serial", "bad_kind", "changed_model")


def _step(run_id: int, index: int, variant: str) -> StepMessage:
    kwargs = quick_step(index % 6, seed=1 if variant == "seed1" else 0)
    t_s, rate, codes = kwargs["t_s"], kwargs["table_rate_dps"], kwargs["codes"]
    extra = {}
    if variant == "empty":
        t_s, rate, codes = t_s[:0], rate[:0], codes[:0]
    elif variant == "backwards":
        t_s = t_s[::-1].copy()
    elif variant == "miscounted":
        extra = {"samples": len(t_s) + 1}
    return StepMessage(run_id=run_id, index=index, commanded_rate_dps=0.0,
                       samples=Samples.from_arrays(t_s, rate, codes), extra=extra)


def _header(serial: str, variant: str) -> dict:
    header = quick_header(serial)
    if variant == "other_serial":
        header["device_serial"] = serial + "-X"
    elif variant == "bad_kind":
        header["channels"] = [{**c, "kind": "banana"} for c in header["channels"]]
    elif variant == "changed_model":
        header["device_model"] = "WIMU-T9"
    return header


class IngestMachine(RuleBasedStateMachine):
    client = None   # set by the test below
    app = None

    @initialize()
    def setup(self) -> None:
        self.agents: dict[str, object] = {}
        self.runs: dict[int, dict] = {}   # run_id -> model
        self.acked: set[tuple[int, object]] = set()
        with self.app.state.session_factory() as session:
            profiles.sync_profiles(session)
            for _ in range(2):
                name = f"sm-{next(_names)}"
                _, token = stations.create_station(session, name)
                self.agents[name] = token
            session.commit()
            for name in list(self.agents):
                for refused in (False, False, True):
                    serial = f"SM-{next(_names)}"
                    run = runs.create_run(session, station_name=name, device_serial=serial,
                                          profile_name="quick", orientation="+z",
                                          radius_m=None, operator="sm")
                    session.flush()
                    if refused:
                        runs.mark_not_started(run, "station offline (test)")
                    self.runs[run.id] = {"station": name, "serial": serial, "refused": refused,
                                         "header": None, "steps": {}}
            session.commit()
        self.sockets = {}
        for name, token in self.agents.items():
            ws = self.client.websocket_connect("/agent/ws")
            ws.__enter__()
            ws.send_text(Hello(protocol_version=PROTOCOL_VERSION, token=token).to_json())
            assert json.loads(ws.receive_text())["type"] == "welcome"
            self.sockets[name] = ws

    def teardown(self) -> None:
        for ws in getattr(self, "sockets", {}).values():
            ws.__exit__(None, None, None)

    # -- sending -------------------------------------------------------------------------

    def _exchange(self, station: str, message, run_id: int, index, valid: bool) -> dict:
        ws = self.sockets[station]
        ws.send_text(message if isinstance(message, str) else message.to_json())
        reply = json.loads(ws.receive_text())
        if reply["type"] == "error":
            assert (reply["run_id"], reply["index"]) == (run_id, index), reply
            assert isinstance(reply["code"], str) and isinstance(reply["retryable"], bool)
        else:
            assert reply == {"type": "ack", "run_id": run_id, "index": index}
            self.acked.add((run_id, index))
        assert (reply["type"] == "ack") == valid, (message if isinstance(message, str)
                                                   else message.type, reply)
        return reply

    def _pick(self, data, started: bool = False) -> tuple[str, int]:
        """A run (`started`: mostly one with a header), and mostly its own station."""
        chosen = sorted(self.runs)
        if started and data.draw(st.integers(0, 3)):
            chosen = [r for r in chosen if self.runs[r]["header"] is not None] or chosen
        run_id = data.draw(st.sampled_from(chosen))
        own = self.runs[run_id]["station"]
        other = next(name for name in self.agents if name != own)
        return data.draw(st.sampled_from([own, own, own, other])), run_id

    def _writable(self, station: str, run_id: int) -> bool:
        model = self.runs[run_id]
        return model["station"] == station and not model["refused"]

    @rule(data=st.data(), variant=st.sampled_from(HEADER_VARIANTS))
    def run_started(self, data, variant: str) -> None:
        station, run_id = self._pick(data)
        model = self.runs[run_id]
        header = _header(model["serial"], variant)
        valid = (self._writable(station, run_id) and variant in ("valid", "changed_model")
                 and model["header"] in (None, header))
        self._exchange(station, RunStarted(run_id=run_id, header=header), run_id, "started",
                       valid)
        if valid:
            model["header"] = header

    @rule(data=st.data(), index=st.integers(0, PLANNED_STEPS + 1),
          variant=st.sampled_from(STEP_VARIANTS))
    def step(self, data, index: int, variant: str) -> None:
        station, run_id = self._pick(data, started=True)
        model = self.runs[run_id]
        valid = (self._writable(station, run_id) and model["header"] is not None
                 and index < PLANNED_STEPS and variant in ("seed0", "seed1")
                 and model["steps"].get(index, variant) == variant)
        self._exchange(station, _step(run_id, index, variant), run_id, index, valid)
        if valid:
            model["steps"][index] = variant

    @rule(data=st.data())
    def run_finished(self, data) -> None:
        station, run_id = self._pick(data)
        model = self.runs[run_id]
        valid = self._writable(station, run_id) and model["header"] is not None
        self._exchange(station, RunFinished(run_id=run_id, outcome="aborted", reason="sm",
                                            steps_total=len(model["steps"])),
                       run_id, "finished", valid)

    @rule(data=st.data(), kind=st.sampled_from(["step", "run_started", "run_finished"]))
    def malformed(self, data, kind: str) -> None:
        station, run_id = self._pick(data)
        index = {"run_started": "started", "run_finished": "finished"}.get(kind, 1)
        frame = json.dumps({"type": kind, "run_id": run_id, "index": 1, "steps_total": "2",
                            "header": [], "outcome": "done"})
        self._exchange(station, frame, run_id, index, False)

    # -- what is stored ------------------------------------------------------------------

    @invariant()
    def stored_never_contradicts_the_run(self) -> None:
        if not getattr(self, "runs", None):
            return
        with self.app.state.session_factory() as db:
            for run_id, model in self.runs.items():
                run = db.get(Run, run_id)
                stored = dict(db.execute(select(Step.index, Step.content_sha256)
                                         .where(Step.run_id == run_id)).all())
                assert all(0 <= i < PLANNED_STEPS for i in stored), stored
                if stored or model["refused"]:
                    assert (run.header is not None) != model["refused"]
                assert run.header == model["header"]  # unchanged once stored, never another
                assert set(stored) == set(model["steps"])  # nothing valid is lost
                for subject in ("started", "finished"):
                    if (run_id, subject) in self.acked:
                        assert run.header is not None
                assert all((run_id, i) in self.acked for i in stored)


def test_ingest_keeps_what_is_stored_consistent_with_its_run(client, app):
    IngestMachine.client, IngestMachine.app = client, app
    machine = IngestMachine.TestCase
    # No shrinking: a failure prints its steps, and shrinking costs minutes on a loaded box.
    machine.settings = settings(max_examples=15, stateful_step_count=40, deadline=None,
                                database=None, phases=[Phase.generate],
                                suppress_health_check=[HealthCheck.too_slow,
                                                       HealthCheck.function_scoped_fixture])
    machine().runTest()

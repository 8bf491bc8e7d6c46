"""Steps of many stations committed in groups: every step stored once and acknowledged with
its own result; a refused step in a group refuses only itself."""
from __future__ import annotations

import asyncio

import pytest
from sqlalchemy import event, func, select

from app.contracts.protocol import RunFinished, RunStarted, Samples, StepMessage
from app.models import Step
from app.services import ingest, profiles, runs, stations
from app.services.group_commit import StepCommitter
from tests.fixtures.run_data import QUICK_RATES_DPS, quick_header, quick_step

STATIONS = [f"lab-{i}" for i in range(6)]


def _step(run_id: int, index: int) -> StepMessage:
    step = quick_step(index)
    return StepMessage(run_id=run_id, index=index, commanded_rate_dps=step["commanded_rate_dps"],
                       samples=Samples.from_arrays(step["t_s"], step["table_rate_dps"],
                                                   step["codes"]))


@pytest.fixture
def started_runs(session_factory) -> dict[str, int]:
    """A started run on each of STATIONS: station name -> run id."""
    with session_factory() as session:
        profiles.sync_profiles(session)
        ids = {}
        for i, name in enumerate(STATIONS):
            stations.create_station(session, name)
            ids[name] = runs.create_run(session, station_name=name,
                                        device_serial=f"WIMU-{i:04d}", profile_name="quick",
                                        orientation="+z", radius_m=None, operator="t").id
        session.commit()
    for i, (name, run_id) in enumerate(ids.items()):
        header = {**quick_header(f"WIMU-{i:04d}"), "station": name}
        ingest.store(session_factory, name, RunStarted(run_id=run_id, header=header))
    return ids


def _stored_steps(session_factory) -> int:
    with session_factory() as session:
        return session.scalar(select(func.count()).select_from(Step))


def test_a_group_is_one_transaction_and_a_refused_step_refuses_only_itself(session_factory,
                                                                         started_runs):
    a, b = STATIONS[0], STATIONS[1]
    items = [(a, _step(started_runs[a], 0)),
             (a, _step(started_runs[b], 0)),     # another station's run: refused
             (b, _step(started_runs[b], 0)),
             (b, _step(started_runs[b], 0))]     # a resend within the group: stored once
    results = ingest.store_group(session_factory, items)
    assert [type(r).__name__ for r in results] == ["Stored", "Refused", "Stored", "Stored"]
    assert isinstance(results[1], ingest.Refused) and results[1].code == "foreign_run"
    assert "belongs to station" in str(results[1])
    assert [r.changed for r in results if isinstance(r, ingest.Stored)] == [True, True, False]
    assert _stored_steps(session_factory) == 2


def test_a_step_sent_twice_in_one_group_is_stored_once(session_factory, started_runs):
    """The group inserts its steps together at the commit, so the second copy is not seen
    until the (run, index) constraint refuses the group; stored one by one, it is a resend."""
    a, b = STATIONS[0], STATIONS[1]
    items = [(a, _step(started_runs[a], 0)), (b, _step(started_runs[b], 0)),
             (a, _step(started_runs[a], 0))]
    results = ingest.store_group(session_factory, items)
    assert [r.changed for r in results if isinstance(r, ingest.Stored)] == [True, True, False]
    assert _stored_steps(session_factory) == 2


def _selects_while_storing(engine, session_factory, items) -> list[str]:
    statements: list[str] = []

    def seen(conn, cursor, statement, parameters, context, executemany) -> None:
        if statement.lstrip().upper().startswith("SELECT"):
            statements.append(statement)

    event.listen(engine, "before_cursor_execute", seen)
    try:
        results = ingest.store_group(session_factory, items)
    finally:
        event.remove(engine, "before_cursor_execute", seen)
    assert all(isinstance(r, ingest.Stored) and r.changed for r in results), results
    return statements


def test_a_group_reads_its_runs_and_stored_steps_in_two_queries_whatever_its_size(
        engine, session_factory, started_runs):
    """Looking up each message's run and step was a round trip each on PostgreSQL; a group
    looks both up once, so a larger group costs no more queries."""
    a = STATIONS[0]
    one = _selects_while_storing(engine, session_factory, [(a, _step(started_runs[a], 0))])
    every = _selects_while_storing(engine, session_factory,
                                   [(name, _step(started_runs[name], i))
                                    for i in (1, 2) for name in STATIONS])
    assert len(one) == len(every) == 2, every


def test_a_run_finished_in_the_group_of_its_last_steps_is_analysed_with_them(
        session_factory, started_runs):
    a = STATIONS[0]
    items: list = [(a, _step(started_runs[a], i)) for i in range(len(QUICK_RATES_DPS))]
    items.append((a, RunFinished(run_id=started_runs[a], outcome="completed",
                                 steps_total=len(QUICK_RATES_DPS))))
    results = ingest.store_group(session_factory, items)
    assert all(isinstance(r, ingest.Stored) and r.changed for r in results), results
    with session_factory() as session:
        run = runs.get_run(session, started_runs[a])
        assert run.status == "completed", run.reason  # not "incomplete": it saw every step
        assert run.calibrations


def test_concurrent_steps_share_commits_and_each_gets_its_own_result(session_factory,
                                                                     started_runs):
    async def all_stations() -> tuple[list[ingest.Stored], int]:
        committer = StepCommitter(session_factory)
        stored = await asyncio.gather(*(committer.store(name, _step(started_runs[name], i))
                                        for i in range(3) for name in STATIONS))
        return stored, committer.groups

    stored, groups = asyncio.run(all_stations())
    assert all(s.changed and s.step_summary for s in stored)
    assert _stored_steps(session_factory) == 3 * len(STATIONS)
    assert groups < 3 * len(STATIONS)  # queued while the first commit ran: grouped

"""The spool: durable, ordered, deleted only by an ack, and reloaded after a restart."""
from __future__ import annotations

import numpy as np

from agent.spool import Spool
from app.contracts.protocol import (
    RunFinished,
    RunStarted,
    Samples,
    StepMessage,
    parse_agent_message,
)


def _step(run_id: int, index: int) -> StepMessage:
    codes = np.full((3, 13), index, dtype=np.int32)
    return StepMessage(run_id=run_id, index=index, commanded_rate_dps=10.0 * index,
                       samples=Samples.from_arrays(np.arange(3.0), np.zeros(3), codes))


def _fill(spool: Spool) -> None:
    spool.put(RunStarted(run_id=1, header={"device_serial": "A"}))
    for index in range(3):
        spool.put(_step(1, index))
    spool.put(RunFinished(run_id=1, outcome="completed", steps_total=3))


def _kinds(spool: Spool) -> list[tuple]:
    out = []
    for _, text in spool.after(-1):
        message = parse_agent_message(text)
        out.append((message.type, getattr(message, "index", None)))
    return out


def test_messages_are_files_on_disk_in_order(tmp_path):
    spool = Spool(tmp_path)
    _fill(spool)
    assert sorted(p.name for p in tmp_path.iterdir()) == [f"{i:012d}.json" for i in range(5)]
    assert _kinds(spool) == [("run_started", None), ("step", 0), ("step", 1), ("step", 2),
                             ("run_finished", None)]
    assert [seq for seq, _ in spool.after(2)] == [3, 4]


def test_only_an_ack_deletes_and_a_repeated_ack_is_harmless(tmp_path):
    spool = Spool(tmp_path)
    _fill(spool)
    assert spool.ack(1, 1) is True
    assert spool.ack(1, 1) is False
    assert spool.ack(2, "started") is False  # another run's ack touches nothing
    assert spool.ack(1, "started") is True
    assert _kinds(spool) == [("step", 0), ("step", 2), ("run_finished", None)]
    assert len(list(tmp_path.iterdir())) == 3


def test_a_restarted_spool_holds_what_was_unacked_and_numbers_on(tmp_path):
    spool = Spool(tmp_path)
    _fill(spool)
    spool.ack(1, 0)
    (tmp_path / "000000000099.tmp").write_text("half a message")  # a write cut by a crash
    again = Spool(tmp_path)
    assert _kinds(again) == [("run_started", None), ("step", 1), ("step", 2),
                             ("run_finished", None)]
    assert not list(tmp_path.glob("*.tmp"))
    assert again.put(_step(2, 0)) == 5
    summary = {run.run_id: run for run in again.pending_runs()}
    assert summary[1].started and summary[1].finished and summary[1].step_indices == [1, 2]
    assert not summary[2].started and summary[2].step_indices == [0]


def test_putting_the_same_key_again_replaces_in_place(tmp_path):
    spool = Spool(tmp_path)
    first = spool.put(RunFinished(run_id=1, outcome="error", reason="x", steps_total=0))
    second = spool.put(RunFinished(run_id=1, outcome="error", reason="y", steps_total=0))
    assert first == second and len(spool) == 1
    assert parse_agent_message(spool.after(-1)[0][1]).reason == "y"


def test_a_replaced_message_is_listed_again_after_what_was_already_taken(tmp_path):
    spool = Spool(tmp_path)
    _fill(spool)
    taken = max(rev for rev, _ in spool.after(-1))
    spool.put(RunFinished(run_id=1, outcome="error", reason="replaced", steps_total=0))
    again = spool.after(taken)
    assert [parse_agent_message(text).reason for _, text in again] == ["replaced"]
    assert spool.after(max(rev for rev, _ in again)) == []


def test_an_unreadable_file_is_kept_aside_not_deleted(tmp_path):
    (tmp_path / "000000000000.json").write_text('{"type": "status", "state": "RUN"}')
    (tmp_path / "000000000001.json").write_text("garbage")
    spool = Spool(tmp_path)
    assert len(spool) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["000000000000.corrupt",
                                                          "000000000001.corrupt"]

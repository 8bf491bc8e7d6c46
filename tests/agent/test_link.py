"""The link against a small real websocket peer: delivery, acks, outages, resends, refusals.

The peer is a `websockets` server on loopback speaking the protocol's server side by hand,
so every outage here is a real closed socket or a real refused connection.
"""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.server import ServerConnection, serve

from agent.link import Link
from agent.spool import Spool
from app.contracts.protocol import (
    CLOSE_BAD_TOKEN,
    Ack,
    Hello,
    RunFinished,
    RunStarted,
    Samples,
    Start,
    Status,
    StepMessage,
    Welcome,
    ack_subject,
    parse_agent_message,
    refusal,
)

WAIT_S = 10.0


def wait_until(predicate, timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached in time")
        time.sleep(0.01)


class Peer:
    """The server side by hand: welcome, ack (or not), record everything, drop on demand."""

    def __init__(self, port: int = 0) -> None:
        self.hellos: list[Hello] = []
        self.received: list = []        # every message after the hello, in arrival order
        self.acking = True
        self.refusals: dict[tuple, str] = {}  # (run_id, ack index) -> error code to answer
        self.refuse_code: int | None = None
        self.connections: list[ServerConnection] = []
        self._server = serve(self._handle, "127.0.0.1", port)
        self.port = self._server.socket.getsockname()[1]
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/agent/ws"

    def _handle(self, ws: ServerConnection) -> None:
        hello = parse_agent_message(ws.recv())
        self.hellos.append(hello)
        if self.refuse_code is not None:
            ws.close(self.refuse_code, "unknown or revoked station token")
            return
        self.connections.append(ws)
        ws.send(Welcome(station="lab-1").to_json())
        try:
            for frame in ws:
                message = parse_agent_message(frame)
                self.received.append(message)
                if isinstance(message, Status):
                    continue
                key = (message.run_id, ack_subject(message))
                if key in self.refusals:
                    ws.send(refusal(self.refusals[key], "refused by the peer", *key).to_json())
                elif self.acking:
                    ws.send(Ack(run_id=message.run_id, index=ack_subject(message)).to_json())
        except ConnectionClosed:
            pass

    def drop_all(self) -> None:
        for ws in list(self.connections):
            ws.close(1012, "service restart")
        self.connections.clear()

    def stop(self) -> None:
        self._server.shutdown()
        self._thread.join()

    def reliable(self) -> list[tuple]:
        return [(m.type, m.run_id, ack_subject(m)) for m in self.received
                if not isinstance(m, Status)]


def _step(index: int) -> StepMessage:
    codes = np.full((4, 13), index, dtype=np.int32)
    return StepMessage(run_id=7, index=index, commanded_rate_dps=50.0 * index,
                       samples=Samples.from_arrays(np.arange(4.0), np.zeros(4), codes))


def _run_messages(steps: int) -> list:
    return [RunStarted(run_id=7, header={"device_serial": "A"}),
            *(_step(i) for i in range(steps)),
            RunFinished(run_id=7, outcome="completed", steps_total=steps)]


def _keys(messages) -> list[tuple]:
    return [(m.type, m.run_id, ack_subject(m)) for m in messages]


@pytest.fixture
def peer():
    p = Peer()
    yield p
    p.stop()


@pytest.fixture
def make_link(tmp_path):
    links = []

    def make(url: str, **kwargs) -> Link:
        kwargs.setdefault("on_command", lambda command: None)
        link = Link(url, "token-1", Spool(tmp_path / "spool"), station_name="lab-1",
                    backoff_initial_s=0.02, backoff_max_s=0.2, **kwargs)
        links.append(link)
        link.start()
        return link

    yield make
    for link in links:
        link.stop()


def test_online_messages_arrive_in_order_and_acks_empty_the_spool(peer, make_link):
    link = make_link(peer.url)
    assert link.online.wait(WAIT_S) and link.station == "lab-1"
    messages = _run_messages(3)
    for message in messages:
        link.send(message)
    wait_until(lambda: len(link.spool) == 0)
    assert peer.reliable() == _keys(messages)
    hello = peer.hellos[0]
    assert hello.token == "token-1" and hello.station_name == "lab-1" and hello.pending == []


def test_an_outage_loses_nothing_and_only_the_latest_status_is_sent_after(peer, make_link):
    link = make_link(peer.url)
    assert link.online.wait(WAIT_S)
    port = peer.port
    peer.stop()
    wait_until(lambda: not link.online.is_set())
    messages = _run_messages(2)
    for i, message in enumerate(messages):
        link.send(message)
        link.send_status(Status(run_id=7, state="RUN", step_index=i))
    assert len(link.spool) == 4  # on disk while the server is down
    back = Peer(port)  # the server comes back on the same address
    try:
        wait_until(lambda: len(link.spool) == 0)
        assert back.reliable() == _keys(messages)
        statuses = [m for m in back.received if isinstance(m, Status)]
        assert [s.step_index for s in statuses] == [3]
        assert [(r.run_id, r.started, r.step_indices, r.finished)
                for r in back.hellos[0].pending] == [(7, True, [0, 1], True)]
    finally:
        back.stop()


def test_unacked_messages_are_resent_in_order_after_a_dropped_connection(peer, make_link):
    peer.acking = False
    link = make_link(peer.url)
    assert link.online.wait(WAIT_S)
    messages = _run_messages(3)
    for message in messages:
        link.send(message)
    wait_until(lambda: len(peer.received) == 5)
    peer.acking = True
    peer.drop_all()
    wait_until(lambda: len(link.spool) == 0)
    assert peer.reliable() == _keys(messages) * 2
    assert link.connections == 2
    assert len(peer.hellos[1].pending[0].step_indices) == 3


class CuttingPeer(Peer):
    """A link that dies before an ack can come back, as a proxy that cuts each connection
    after some tens of kB: a message is acked only if no other follows it within
    `QUIET_S`; one that follows sooner cuts the connection."""

    QUIET_S = 0.2

    def _handle(self, ws: ServerConnection) -> None:
        self.hellos.append(parse_agent_message(ws.recv()))
        ws.send(Welcome(station="lab-1").to_json())
        try:
            frame = ws.recv()
            while True:
                message = parse_agent_message(frame)
                self.received.append(message)
                try:
                    frame = ws.recv(timeout=self.QUIET_S)
                except TimeoutError:
                    ws.send(Ack(run_id=message.run_id, index=ack_subject(message)).to_json())
                    frame = ws.recv()
                else:
                    ws.close(1011, "cut")
                    return
        except ConnectionClosed:
            pass


def test_a_backlog_drains_over_a_link_cut_before_any_ack_comes_back(make_link, tmp_path):
    held = Spool(tmp_path / "spool")  # held before the link connects, as after an outage
    messages = _run_messages(3)
    for message in messages:
        held.put(message)
    cutting = CuttingPeer()
    try:
        link = make_link(cutting.url)
        # Sent back to back, the backlog was cut at its second message on every connection.
        wait_until(lambda: len(link.spool) == 0)
        assert len(cutting.hellos) <= len(messages) + 1
    finally:
        cutting.stop()


def test_a_message_replaced_after_it_was_sent_is_sent_again_on_the_same_connection(
        peer, make_link):
    peer.acking = False  # the first version stays held, as when its ack has not come yet
    link = make_link(peer.url)
    assert link.online.wait(WAIT_S)
    link.send(RunFinished(run_id=7, outcome="error", reason="first", steps_total=0))
    wait_until(lambda: len(peer.received) == 1)
    link.send(RunFinished(run_id=7, outcome="error", reason="second", steps_total=0))
    wait_until(lambda: len(peer.received) == 2)
    assert [m.reason for m in peer.received] == ["first", "second"]
    assert len(peer.hellos) == 1 and link.connections == 1


def test_a_fatal_refusal_stops_the_link_and_says_why(peer, make_link):
    peer.refuse_code = CLOSE_BAD_TOKEN
    link = make_link(peer.url)
    assert link.wait_stopped(WAIT_S)
    assert "unknown or revoked station token" in link.fatal_reason
    assert str(CLOSE_BAD_TOKEN) in link.fatal_reason


def test_the_link_keeps_retrying_an_absent_server(make_link, tmp_path):
    dead = Peer()
    port = dead.port
    dead.stop()
    link = make_link(f"ws://127.0.0.1:{port}/agent/ws")
    link.send(RunStarted(run_id=1, header={}))
    time.sleep(0.5)  # several backoff rounds against a refused port
    assert not link.online.is_set() and not link.wait_stopped(0)
    back = Peer(port)
    try:
        wait_until(lambda: len(link.spool) == 0)
    finally:
        back.stop()


def test_commands_reach_the_station(peer, make_link):
    commands = []
    link = make_link(peer.url, on_command=commands.append)
    assert link.online.wait(WAIT_S)
    start = Start(run_id=3, profile="quick", device_serial="WIMU-1")
    peer.connections[0].send(start.to_json())
    wait_until(lambda: commands == [start])


def test_a_message_refused_for_good_is_set_aside_and_a_retryable_one_is_resent(
        peer, make_link, tmp_path):
    peer.refusals = {(7, 1): "step_conflict", (7, 2): "before_start"}
    link = make_link(peer.url)
    assert link.online.wait(WAIT_S)
    messages = _run_messages(3)
    for message in messages:
        link.send(message)
    wait_until(lambda: len(peer.received) == 5)
    # The acks, the refusal for good and the retryable one each come when they come: wait
    # until only one message is held, then say which.
    wait_until(lambda: len(link.spool) == 1)
    assert link.spool.holds(7, 2)
    spool_dir = tmp_path / "spool"
    refused = sorted(spool_dir.glob("*.refused"))
    assert len(refused) == 1 and parse_agent_message(refused[0].read_text()).index == 1
    assert "refused by the peer" in refused[0].with_suffix(".reason").read_text()
    peer.refusals = {}
    peer.drop_all()
    wait_until(lambda: len(link.spool) == 0)
    assert peer.reliable()[5:] == [("step", 7, 2)]  # the retryable one only, once more
    # A restarted agent does not pick the refused message up again.
    assert len(Spool(spool_dir)) == 0 and sorted(spool_dir.glob("*.refused")) == refused


def test_a_refused_header_sets_the_whole_run_aside(peer, make_link, tmp_path):
    peer.acking = False
    peer.refusals = {(7, "started"): "bad_header"}
    held = Spool(tmp_path / "spool")  # all held before the link connects: no race with puts
    for message in _run_messages(2):
        held.put(message)
    link = make_link(peer.url)
    wait_until(lambda: len(link.spool) == 0)
    assert len(list((tmp_path / "spool").glob("*.refused"))) == 4

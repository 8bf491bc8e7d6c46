"""The agent's store-and-forward spool: every message that needs an ack, on disk before sending.

One file per message, `SEQ.json` in send order, written to a temporary name, fsynced and
renamed (then the directory fsynced), so a crash or power cut leaves either the whole message
or none of it. A file is deleted only when the server acknowledges its message, never
because an upload failed. After a restart the spool reloads what it holds, in order.

A message the server refuses for good (an `error` with `retryable` false) is set aside:
renamed `SEQ.refused`, the server's reason beside it in `SEQ.reason`, and never resent; a
person decides what it was. Nothing the agent captured is deleted by a refusal.
"""
from __future__ import annotations

import logging
import os
import threading
from pathlib import Path

from app.contracts.protocol import (
    AckSubject,
    PendingRun,
    ProtocolError,
    Reliable,
    RunFinished,
    RunStarted,
    StepMessage,
    ack_subject,
    parse_agent_message,
)

log = logging.getLogger(__name__)

Key = tuple[int, AckSubject]  # (run_id, "started" | step index | "finished")


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class Spool:
    """Unacknowledged reliable messages, durable and ordered; safe to use from any thread."""

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        # seq -> (key, JSON text, revision); insertion order is seq order (seqs only grow,
        # reload sorts). One counter numbers both: a new message's seq and revision are the
        # same number, a replacement keeps its place (seq) but takes the next revision, so a
        # sender that tracks revisions sees it again (see `after`).
        self._entries: dict[int, tuple[Key, str, int]] = {}
        self._seq_of: dict[Key, int] = {}
        self._next_seq = 0
        self._load()

    def _path(self, seq: int) -> Path:
        return self.directory / f"{seq:012d}.json"

    def _load(self) -> None:
        for tmp in self.directory.glob("*.tmp"):
            tmp.unlink()  # a write that never reached its rename: the message was never sent
        for path in sorted(self.directory.glob("*.json")):
            seq = int(path.stem)
            text = path.read_text(encoding="utf-8")
            try:
                message = parse_agent_message(text)
                if not isinstance(message, (RunStarted, StepMessage, RunFinished)):
                    raise ProtocolError(f"a {message.type!r} message is never spooled")
            except ProtocolError as exc:
                # Kept aside, not deleted: a human decides what an unreadable record was.
                path.rename(path.with_suffix(".corrupt"))
                log.error("spool file %s is unreadable (%s); moved aside as .corrupt", path, exc)
                continue
            key = (message.run_id, ack_subject(message))
            self._entries[seq] = (key, text, seq)
            self._seq_of[key] = seq
            self._next_seq = max(self._next_seq, seq + 1)

    def put(self, message: Reliable) -> int:
        """Write `message` durably and return its sequence number; replaces one of equal key."""
        key = (message.run_id, ack_subject(message))
        text = message.to_json()
        with self._lock:
            revision = self._next_seq
            self._next_seq += 1
            seq = self._seq_of.get(key, revision)
            path = self._path(seq)
            tmp = path.with_suffix(".tmp")
            with open(tmp, "w", encoding="utf-8") as fh:
                fh.write(text)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
            _fsync_dir(self.directory)
            self._entries[seq] = (key, text, revision)
            self._seq_of[key] = seq
        return seq

    def ack(self, run_id: int, subject: AckSubject) -> bool:
        """Delete the message the server acknowledged; False if it was not (or no longer) held."""
        with self._lock:
            seq = self._seq_of.pop((run_id, subject), None)
            if seq is None:
                return False
            del self._entries[seq]
            self._path(seq).unlink(missing_ok=True)
        return True

    def set_aside(self, run_id: int, subject: AckSubject | None, reason: str) -> int:
        """Stop resending the refused message (every message of the run if `subject` is None);
        kept on disk as .refused with the reason. The number of messages set aside."""
        with self._lock:
            keys = [key for key in self._seq_of if key[0] == run_id
                    and (subject is None or key[1] == subject)]
            for key in keys:
                seq = self._seq_of.pop(key)
                del self._entries[seq]
                path = self._path(seq)
                path.with_suffix(".reason").write_text(reason + "\n", encoding="utf-8")
                if path.exists():
                    os.replace(path, path.with_suffix(".refused"))
            if keys:
                _fsync_dir(self.directory)
        for key in keys:
            log.error("run %s %s refused for good by the server, set aside in %s: %s",
                      key[0], key[1], self.directory, reason)
        return len(keys)

    def holds(self, run_id: int, subject: AckSubject) -> bool:
        """Whether a message of this key waits for its ack."""
        with self._lock:
            return (run_id, subject) in self._seq_of

    def after(self, revision: int) -> list[tuple[int, str]]:
        """(revision, JSON text) of every held message put after `revision` (new, or replaced
        since), in spool order; the highest revision returned is where to continue from."""
        with self._lock:
            return [(rev, text) for _, text, rev in self._entries.values() if rev > revision]

    def pending_runs(self) -> list[PendingRun]:
        """What is held, per run, for the hello."""
        runs: dict[int, dict] = {}
        with self._lock:
            keys = [key for key, _, _ in self._entries.values()]
        for run_id, subject in keys:
            run = runs.setdefault(run_id, {"run_id": run_id, "step_indices": []})
            if subject in ("started", "finished"):
                run[subject] = True
            else:
                run["step_indices"].append(subject)
        return [PendingRun(**run) for run in runs.values()]

    def __len__(self) -> int:
        with self._lock:
            return len(self._entries)

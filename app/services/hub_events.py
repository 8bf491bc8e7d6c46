"""The live feed's events, typed: what the station hub publishes to the pages' streams.

One frozen dataclass per kind, each naming itself in `type` (the SSE streams and the tests
switch on it). `to_dict` / `from_dict` round-trip an event through JSON-able data, so an event
can cross a process boundary (a bus between server replicas) and arrive as the same event.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar


@dataclass(frozen=True)
class StationOnline:
    """A station's agent connected (online) or went away."""

    type: ClassVar[str] = "station"
    station: str
    online: bool


@dataclass(frozen=True)
class StationStatus:
    """A station's throttled live state (the agent's status message, without its type)."""

    type: ClassVar[str] = "status"
    station: str
    status: dict[str, Any]


@dataclass(frozen=True)
class RunBegan:
    """A run's run_started was stored."""

    type: ClassVar[str] = "run_started"
    run_id: int
    station: str


@dataclass(frozen=True)
class StepStored:
    """A new step was stored; its figures are the database's summary of it."""

    type: ClassVar[str] = "step"
    run_id: int
    station: str
    index: int
    commanded_rate_dps: float
    n_samples: int
    table_rate_mean_dps: float | None
    mean_lsb: dict[str, float | None]


@dataclass(frozen=True)
class RunFinal:
    """A run's run_finished was stored: the last event of the run's feed."""

    type: ClassVar[str] = "final"
    run_id: int
    station: str
    outcome: str
    reason: str | None
    steps_total: int | None


@dataclass(frozen=True)
class StationSnapshot:
    """The first event of a station's feed: where it stands now."""

    type: ClassVar[str] = "snapshot"
    station: str
    online: bool
    active_run_id: int | None
    status: dict[str, Any] | None


@dataclass(frozen=True)
class RunSnapshot:
    """The first event of a run's feed: what this server saw of it (empty if nothing)."""

    type: ClassVar[str] = "snapshot"
    run_id: int
    station: str | None
    status: dict[str, Any] | None
    steps: tuple[StepStored, ...] = field(default=())
    final: RunFinal | None = None


@dataclass(frozen=True)
class Overflow:
    """The watcher fell too far behind; its feed ends (the page reconnects afresh)."""

    type: ClassVar[str] = "overflow"


# Published on the bus (snapshots are made per subscriber, never published).
BusEvent = StationOnline | StationStatus | RunBegan | StepStored | RunFinal
HubEvent = BusEvent | StationSnapshot | RunSnapshot | Overflow
_BUS_KINDS: dict[str, type[BusEvent]] = {
    kind.type: kind for kind in (StationOnline, StationStatus, RunBegan, StepStored, RunFinal)}


def to_dict(event: BusEvent) -> dict[str, Any]:
    """The event as JSON-able data, naming its kind in "type"."""
    return {"type": event.type, **asdict(event)}


def from_dict(data: dict[str, Any]) -> BusEvent:
    """The event `to_dict` gave; ValueError naming the kind if it is not a bus event."""
    fields = dict(data)
    kind = _BUS_KINDS.get(fields.pop("type", None))
    if kind is None:
        raise ValueError(f"expected a hub event type, one of {sorted(_BUS_KINDS)}, "
                         f"got {data.get('type')!r}")
    return kind(**fields)

"""The agent <-> server wire messages (docs/agent-protocol.md), shared by both ends.

Every message is one JSON text frame with a `type` field. `parse_agent_message` and
`parse_server_message` refuse anything oversized or malformed with a `ProtocolError` whose
message says what was expected; the server checks the hello's `protocol_version`. Only what
every database column can hold gets through: no NaN or Infinity (PostgreSQL's JSON refuses
them), integers within 64 bits, nesting at most MAX_NESTING_DEPTH levels.

A step's samples travel as base64 of little-endian arrays (`Samples`): float64 times and table
rates, and the codes in row-major (sample, channel) order as int16 when they fit (every WIMU
channel does), else int32. For a quick-profile step that is ~35 % smaller than JSON lists and
decodes ~3x faster (docs/agent-protocol.md, "Sizes").

Over 300 lines on purpose: every message a third-party agent must implement is here, in the
order docs/agent-protocol.md gives them, so the two read side by side; the JSON rules live in
`strict_json`.
"""
from __future__ import annotations

import base64
import binascii
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError, model_validator

from app.contracts import strict_json
from app.contracts.strict_json import INT64_MAX

PROTOCOL_VERSION = 1
# A step of 60 000 samples x 13 channels is ~5.4 MB of base64; 8 MiB leaves room for the rest.
MAX_MESSAGE_BYTES = 8 * 1024 * 1024
# Five minutes at the WIMU's 200 Hz: far above any profile's dwell (the longest is ~6 s).
MAX_SAMPLES_PER_STEP = 60_000
MAX_CHANNELS = 64
MAX_TEXT_CHARS = 2_000  # reasons, error messages, names
# A run.json header is 3 levels deep; 32 leaves room and keeps every later encoder (the JSON
# columns, the live feed) far from Python's recursion limit.
MAX_NESTING_DEPTH = 32

# Close codes the server uses when it ends a connection (RFC 6455 leaves 4000-4999 to apps).
CLOSE_BAD_TOKEN = 4001        # unknown or revoked station token: fatal for the agent
CLOSE_BAD_VERSION = 4002      # protocol version not spoken by the server: fatal
CLOSE_BAD_HELLO = 4003        # first message missing, late or not a hello
CLOSE_REPLACED = 4009         # another connection authenticated with the same token: fatal
CLOSE_STORAGE_FAILED = 1011   # the server could not store a message; reconnect and resend
FATAL_CLOSE_CODES = frozenset({CLOSE_BAD_TOKEN, CLOSE_BAD_VERSION, CLOSE_REPLACED})

# Stable codes of the server's `error` frames (docs/agent-protocol.md, "Refusals"), and whether
# resending the same message can ever succeed. A non-retryable message is set aside by the
# agent (agent/spool.py) instead of being resent forever.
ERROR_CODES: dict[str, bool] = {
    "malformed": False,          # not JSON, unknown type, a field missing or of the wrong type
    "too_large": False,          # over MAX_MESSAGE_BYTES
    "unexpected_hello": False,   # a hello after the first message
    "unknown_run": False,        # no run with this id
    "foreign_run": False,        # the run belongs to another station
    "run_not_started": False,    # the server refused to start this run (offline, busy)
    "bad_header": False,         # the header does not follow the schema
    "header_mismatch": False,    # the header contradicts its run (serial, station, mount, plan)
    "header_conflict": False,    # a different header than the one stored
    "outside_plan": False,       # a step index beyond the run's planned steps
    "bad_step": False,           # samples disagree with their counts, time does not increase...
    "step_conflict": False,      # a different payload for a stored step
    "refused": False,            # any other refusal; the message says why
    "before_start": True,        # a step or run_finished before the run's run_started is stored
    "internal": True,            # a fault of the server's; a fixed server may take the resend
    "storage_failed": True,      # the database failed; the connection closes with 1011
    "bad_hello": False,          # then close 4003
    "bad_token": False,          # then close 4001
    "bad_version": False,        # then close 4002
    "replaced": False,           # then close 4009
}
ErrorCode = Literal["malformed", "too_large", "unexpected_hello", "unknown_run", "foreign_run",
                    "run_not_started", "bad_header", "header_mismatch", "header_conflict",
                    "outside_plan", "bad_step", "step_conflict", "refused", "before_start",
                    "internal", "storage_failed", "bad_hello", "bad_token", "bad_version",
                    "replaced"]

RunId = Annotated[int, Field(ge=1)]
StepIndex = Annotated[int, Field(ge=0, le=100_000)]
Text = Annotated[str, Field(max_length=MAX_TEXT_CHARS)]


class ProtocolError(ValueError):
    """A message that does not follow the protocol; the text says what was expected.

    `code` is its ERROR_CODES entry; `run_id` and `index` name the message refused, as far as
    its JSON said (None when it did not, or not as the right type)."""

    def __init__(self, message: str, code: str = "malformed", run_id: int | None = None,
                 index: int | str | None = None) -> None:
        super().__init__(message)
        self.code, self.run_id, self.index = code, run_id, index


class _Message(BaseModel):
    # Strict: no text for a number, no number for a bool; a field the other end does not know
    # is refused.
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    def to_json(self) -> str:
        return self.model_dump_json()


def _b64_array(text: str, dtype: str, count: int, field: str) -> np.ndarray:
    try:
        raw = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise ValueError(f"{field}: expected base64 text") from None
    itemsize = np.dtype(dtype).itemsize
    if len(raw) != count * itemsize:
        raise ValueError(f"{field}: {len(raw)} bytes decoded; expected {count} values of "
                         f"{itemsize} bytes ({dtype})")
    return np.frombuffer(raw, dtype=dtype)


def _smallest_int_dtype(codes: np.ndarray) -> Literal["<i2", "<i4"]:
    if not codes.size:
        return "<i2"
    low, high = int(codes.min()), int(codes.max())
    if np.iinfo("<i2").min <= low and high <= np.iinfo("<i2").max:
        return "<i2"
    if np.iinfo("<i4").min <= low and high <= np.iinfo("<i4").max:
        return "<i4"
    raise ValueError(f"codes: raw codes {low}..{high} do not fit in int32")


class Samples(_Message):
    """A step's accepted samples: base64 of little-endian float64, float64 and integer arrays."""

    encoding: Literal["b64-le/1"] = "b64-le/1"
    n_samples: int = Field(ge=0, le=MAX_SAMPLES_PER_STEP)
    n_channels: int = Field(ge=1, le=MAX_CHANNELS)
    t_s: str            # float64 seconds
    table_rate_dps: str  # float64, the rate the controller reported
    codes_dtype: Literal["<i2", "<i4"]
    codes: str          # raw codes, row-major (sample, channel)

    @model_validator(mode="after")
    def _check_lengths(self) -> Samples:
        self.arrays()
        return self

    @classmethod
    def from_arrays(cls, t_s: np.ndarray, table_rate_dps: np.ndarray,
                    codes: np.ndarray) -> Samples:
        codes = np.asarray(codes)
        if codes.ndim != 2:
            raise ValueError(f"codes: expected a (samples, channels) array, got shape "
                             f"{codes.shape}")
        codes_dtype = _smallest_int_dtype(codes)

        def enc(array: np.ndarray, dtype: str) -> str:
            return base64.b64encode(np.ascontiguousarray(array, dtype=dtype).tobytes()).decode()

        return cls(n_samples=codes.shape[0], n_channels=codes.shape[1],
                   t_s=enc(t_s, "<f8"), table_rate_dps=enc(table_rate_dps, "<f8"),
                   codes_dtype=codes_dtype, codes=enc(codes, codes_dtype))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(t_s float64, table_rate_dps float64, codes int of shape (samples, channels))."""
        n = self.n_samples
        t_s = _b64_array(self.t_s, "<f8", n, "t_s")
        rate = _b64_array(self.table_rate_dps, "<f8", n, "table_rate_dps")
        codes = _b64_array(self.codes, self.codes_dtype, n * self.n_channels, "codes")
        if not (np.all(np.isfinite(t_s)) and np.all(np.isfinite(rate))):
            raise ValueError("t_s and table_rate_dps must be finite numbers")
        return t_s, rate, codes.reshape(n, self.n_channels)


# ---- agent -> server ---------------------------------------------------------------------


class PendingRun(_Message):
    """What the agent still holds unacknowledged for one run, told in its hello."""

    run_id: RunId
    started: bool = False          # run_started not yet acknowledged
    step_indices: list[StepIndex] = Field(default_factory=list, max_length=100_000)
    finished: bool = False         # run_finished not yet acknowledged


class Hello(_Message):
    type: Literal["hello"] = "hello"
    protocol_version: int
    token: str = Field(min_length=1, max_length=256)
    station_name: str | None = Field(None, max_length=64)
    software_version: str = Field("", max_length=64)
    active_run_id: RunId | None = None    # the run being captured now, if any
    pending: list[PendingRun] = Field(default_factory=list, max_length=10_000)


class Status(_Message):
    """The throttled live state of the station; never spooled, never acknowledged."""

    type: Literal["status"] = "status"
    run_id: RunId | None = None
    state: str = Field(max_length=32)   # TestState value, or "idle" between runs
    table_rate_dps: float | None = None
    accelerating: bool = False
    step_index: int | None = None        # the step the table is in now
    steps_total: int | None = None       # the run's planned step count (its profile's)
    steps_written: int | None = None     # steps closed and on the agent's disk
    elapsed_s: float | None = None       # wall time since the run started
    estop: bool = False
    packets_accepted: int = Field(0, ge=0)
    packets_rejected: dict[str, int] = Field(default_factory=dict, max_length=64)


class RunStarted(_Message):
    type: Literal["run_started"] = "run_started"
    run_id: RunId
    # The run.json header as the capture wrote it; the server checks it against
    # docs/schemas/run_header.json (app/contracts/header.py) and the run.
    header: dict[str, Any] = Field(description="the run.json header (run_header.json)")


class StepMessage(_Message):
    type: Literal["step"] = "step"
    run_id: RunId
    index: StepIndex
    commanded_rate_dps: float = Field(allow_inf_nan=False)
    samples: Samples
    extra: dict[str, Any] = Field(default_factory=dict)


class RunFinished(_Message):
    type: Literal["run_finished"] = "run_finished"
    run_id: RunId
    outcome: Literal["completed", "aborted", "error"]
    reason: Text = ""
    steps_total: int = Field(ge=0)       # steps the agent captured and sent
    # The final run.json header (outcome, packet counts): only header.FINAL_FIELDS may differ
    # from the run_started header.
    header: dict[str, Any] | None = Field(None, description="the final run.json header "
                                                            "(run_header.json)")


class AgentError(_Message):
    """Something the agent could not do (e.g. a command it did not understand)."""

    type: Literal["error"] = "error"
    message: Text
    run_id: RunId | None = None


AgentMessage = Annotated[Hello | Status | RunStarted | StepMessage | RunFinished | AgentError,
                         Field(discriminator="type")]
# The messages the agent spools and the server acknowledges.
Reliable = RunStarted | StepMessage | RunFinished

# ---- server -> agent ---------------------------------------------------------------------


class Welcome(_Message):
    type: Literal["welcome"] = "welcome"
    station: str
    protocol_version: int = PROTOCOL_VERSION


class Start(_Message):
    type: Literal["start"] = "start"
    run_id: RunId
    profile: str = Field(max_length=64)
    device_serial: str = Field(min_length=1, max_length=32)
    orientation: str = Field("+z", max_length=16)
    radius_m: float | None = Field(None, gt=0, allow_inf_nan=False)
    operator: str = Field("", max_length=128)


class Abort(_Message):
    type: Literal["abort"] = "abort"
    run_id: RunId
    reason: Text = ""


AckSubject = StepIndex | Literal["started", "finished"]


class Ack(_Message):
    """The server stored (and committed) the message named by run_id and index."""

    type: Literal["ack"] = "ack"
    run_id: RunId
    index: AckSubject


class ServerError(_Message):
    """A refusal. `run_id`/`index` name the message refused (null when the frame named none);
    `retryable` False: resending the same message can never succeed (ERROR_CODES)."""

    type: Literal["error"] = "error"
    code: ErrorCode
    retryable: bool
    message: Text
    run_id: RunId | None = None
    index: AckSubject | None = None


def refusal(code: str, message: str, run_id: int | None = None,
            index: int | str | None = None) -> ServerError:
    """The error frame for a refusal of `code` (retryable as ERROR_CODES says)."""
    return ServerError.model_validate({"code": code, "retryable": ERROR_CODES[code],
                                       "message": message[:MAX_TEXT_CHARS],
                                       "run_id": run_id, "index": index})


ServerMessage = Annotated[Welcome | Start | Abort | Ack | ServerError,
                          Field(discriminator="type")]


def ack_subject(message: Reliable) -> AckSubject:
    """The `index` of the ack that acknowledges this message."""
    if isinstance(message, RunStarted):
        return "started"
    if isinstance(message, RunFinished):
        return "finished"
    return message.index


# ---- parsing -----------------------------------------------------------------------------

_AGENT = TypeAdapter(AgentMessage)
_SERVER = TypeAdapter(ServerMessage)
_AGENT_TYPES = "hello, status, run_started, step, run_finished, error"
_SERVER_TYPES = "welcome, start, abort, ack, error"


def _describe(exc: ValidationError, limit: int = 3) -> str:
    parts = []
    for error in exc.errors()[:limit]:
        where = ".".join(str(p) for p in error["loc"]) or "message"
        parts.append(f"{where}: {error['msg']}")
    more = len(exc.errors()) - limit
    return "; ".join(parts) + (f"; and {more} more" if more > 0 else "")


def _parse(frame: str | bytes, adapter: TypeAdapter[Any], types: str) -> Any:
    if isinstance(frame, (bytes, bytearray, memoryview)):
        raise ProtocolError("expected a JSON text frame, got a binary frame")
    size = len(frame.encode("utf-8"))
    if size > MAX_MESSAGE_BYTES:
        raise ProtocolError(f"message of {size} bytes exceeds the limit of "
                            f"{MAX_MESSAGE_BYTES} bytes", "too_large")
    try:
        data = strict_json.loads(frame, MAX_NESTING_DEPTH)
    except ValueError as exc:
        raise ProtocolError(str(exc)) from None
    if not isinstance(data, dict) or "type" not in data:
        raise ProtocolError(f"expected a JSON object with a 'type' field, one of: {types}")
    try:
        return adapter.validate_python(data)
    except ValidationError as exc:
        raise ProtocolError(f"bad {str(data['type'])[:40]!r} message: {_describe(exc)}",
                            "malformed", *_names(data)) from None


def _names(data: dict[str, Any]) -> tuple[int | None, int | str | None]:
    """(run_id, ack index) of a refused message, as far as its JSON gives them."""
    def whole(value: Any, low: int, high: int) -> int | None:
        valid = isinstance(value, int) and not isinstance(value, bool) and low <= value <= high
        return value if valid else None

    run_id = whole(data.get("run_id"), 1, INT64_MAX)
    index: int | str | None = {"run_started": "started", "run_finished": "finished"}.get(
        str(data.get("type")))
    if data.get("type") == "step":
        index = whole(data.get("index"), 0, 100_000)
    return run_id, index


def parse_agent_message(frame: str | bytes) -> Hello | Status | RunStarted | StepMessage | \
        RunFinished | AgentError:
    """A message from an agent, validated; raises ProtocolError."""
    message: Hello | Status | RunStarted | StepMessage | RunFinished | AgentError = _parse(
        frame, _AGENT, _AGENT_TYPES)
    return message


def parse_server_message(frame: str | bytes) -> Welcome | Start | Abort | Ack | ServerError:
    """A message from the server, validated; raises ProtocolError."""
    message: Welcome | Start | Abort | Ack | ServerError = _parse(frame, _SERVER, _SERVER_TYPES)
    return message

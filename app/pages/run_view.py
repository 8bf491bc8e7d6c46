"""Page queries for one run: the live page (and its pushed fragments) and the run detail."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from markupsafe import Markup
from sqlalchemy import select
from sqlalchemy.orm import Session, selectinload

from app.calibration.datasheet import datasheet_conversion
from app.contracts.orientation import Mount, OrientationError
from app.models import RUN_FINISHED, AcceptanceLimit, Run, RunReference, Step
from app.pages import charts
from app.pages.dashboard import Light, progress_of, status_lights
from app.pages.outcomes import (
    JudgedCalibration,
    device_model,
    display_order,
    judge_calibration,
    latest_versions,
    role,
    run_outcome,
)
from app.pages.progress import Progress
from app.services import equipment, runs, verification
from app.services.limits import LimitBook, load_limits

# The channels a live page watches, by stimulus: the outputs on the stimulated axis.
WATCHED_CHANNELS = {"rate": ("gyro_{axis}_440", "gyro_{axis}_2000"),
                    "azimuth": ("gyro_{axis}_440", "gyro_{axis}_2000"),
                    "centripetal": ("acc_{axis}",),
                    "static": ("acc_{axis}",)}
SENSOR_TRACE_POINTS_PER_STEP = 120  # enough to see noise and transients, cheap to send
LIVE_WINDOW_POINTS = 6000           # the browser keeps this many points per live trace


def watched_channels(run: Run) -> list[str]:
    stimulus = run.profile_snapshot["stimulus"]
    try:
        axis, _sign = Mount.parse(run.orientation).aligned(
            "rate" if stimulus in ("azimuth", "static") else stimulus)
    except OrientationError:
        return []
    return [pattern.format(axis=axis) for pattern in WATCHED_CHANNELS.get(stimulus, ())]


def live_status(hub, run: Run) -> dict[str, Any] | None:
    """The station's latest status if it is about this run."""
    live = (hub.online_stations() if hub is not None else {}).get(run.station.name)
    status = live["status"] if live else None
    return status if status and status.get("run_id") == run.id else None


@dataclass
class LiveState:
    """What the status fragment shows; rebuilt for every pushed status."""

    run: Run
    finished: bool
    status: dict[str, Any] | None
    lights: dict[str, Light]
    progress: Progress
    packets_accepted: int | None
    packets_rejected: dict[str, int]


def live_state(run: Run, online: bool, status: dict[str, Any] | None,
               steps_stored: int) -> LiveState:
    finished = run.status in RUN_FINISHED
    if status and not finished:  # a finished run's own counts are final, and survive restarts
        accepted, rejected = status.get("packets_accepted"), status.get("packets_rejected") or {}
    else:
        accepted = run.packets_accepted
        rejected = {"total": run.packets_rejected} if run.packets_rejected else {}
    lights = status_lights(online, status)
    if finished:
        lights = {**lights, "motion": Light("off", "run finished")}
    return LiveState(run, finished, status, lights, progress_of(run, status, steps_stored),
                     accepted, rejected)


@dataclass
class StepRow:
    step: Step
    channels: dict[str, dict[str, Any]]   # watched channel -> {mean_lsb, std_lsb, ...}


def step_rows(steps: list[Step], channels: list[str]) -> list[StepRow]:
    return [StepRow(step, {name: step.summary.get("channels", {}).get(name, {})
                           for name in channels}) for step in steps]


def stored_steps(session: Session, run_id: int) -> list[Step]:
    return list(session.scalars(select(Step).where(Step.run_id == run_id).order_by(Step.index)))


def response_so_far(rows: list[StepRow], channel: str | None) -> Markup:
    points = [(r.step.index, r.step.commanded_rate_dps, r.channels[channel].get("mean_lsb"),
               r.channels[channel].get("std_lsb")) for r in rows] if channel else []
    return charts.figure_json(charts.step_means(points, channel or ""))


@dataclass
class TracePoints:
    """One stored step's samples, thinned for the live charts: sample time, the table rate
    the controller reported, and the watched channels' codes (by trace index)."""

    t_s: list[float]
    rate_dps: list[float]
    codes: dict[int, list[int]]


def trace_points(session: Session, run_id: int, index: int,
                 channels: list[str]) -> TracePoints:
    _step, data, names = runs.step_samples(session, run_id, index)
    stride = max(1, len(data.t_s) // SENSOR_TRACE_POINTS_PER_STEP)
    columns = {i: names.index(name) for i, name in enumerate(channels) if name in names}
    return TracePoints([float(t) for t in data.t_s[::stride]],
                       [float(r) for r in data.table_rate_dps[::stride]],
                       {i: [int(c) for c in data.codes[::stride, col]]
                        for i, col in columns.items()})


@dataclass
class LivePage:
    run: Run
    channels: list[str]
    state: LiveState
    rows: list[StepRow]
    rate_figure: Markup
    sensor_figure: Markup
    response_figure: Markup
    window_points: int = LIVE_WINDOW_POINTS

    @property
    def drawn_steps(self) -> int:
        """The next step index after those whose samples the sensor chart was drawn with."""
        return self.rows[-1].step.index + 1 if self.rows else 0


def live_page(session: Session, hub, run_id: int) -> LivePage:
    run = runs.get_run(session, run_id)
    channels = watched_channels(run)
    steps = stored_steps(session, run_id)
    rows = step_rows(steps, channels)
    online = run.station.name in (hub.online_stations() if hub is not None else {})
    state = live_state(run, online, live_status(hub, run), len(steps))
    drawn = TracePoints([], [], {i: [] for i in range(len(channels))})
    for step in steps:
        points = trace_points(session, run_id, step.index, channels)
        drawn.t_s += points.t_s
        drawn.rate_dps += points.rate_dps
        for i, values in points.codes.items():
            drawn.codes[i] += values
    return LivePage(
        run, channels, state, rows,
        rate_figure=charts.figure_json(charts.live_rate(drawn.t_s, drawn.rate_dps)),
        sensor_figure=charts.figure_json(charts.live_sensor(channels, drawn.t_s, drawn.codes)),
        response_figure=response_so_far(rows, channels[0] if channels else None))


# ---- run detail ----------------------------------------------------------------------------


@dataclass(frozen=True)
class ValueRow:
    label: str
    value: float | None
    stderr: float | None
    unit: str
    datasheet: float | None = None
    outcome: str | None = None          # None: not a judged quantity
    limit: AcceptanceLimit | None = None


def value_rows(judged: JudgedCalibration, limit_book: LimitBook) -> list[ValueRow]:
    c, record = judged.calibration, judged.calibration.record
    nominal = datasheet_conversion(c.channel) or (None, None)
    unit, channel_role = c.unit, role(c)
    limit_set, model = limit_book.version(c.limits_version), device_model(c)

    def limit(quantity):
        return limit_set.find(c.channel, quantity, channel_role, model)

    rows = [
        ValueRow("Zero offset", c.zero_offset_lsb, c.zero_offset_stderr, "lsb", nominal[0],
                 judged.outcomes.get("zero_offset_lsb"), limit("zero_offset_lsb")),
        ValueRow("Sensitivity", c.sensitivity, c.sensitivity_stderr, f"lsb/({unit})",
                 nominal[1], judged.outcomes.get("sensitivity"), limit("sensitivity")),
        ValueRow("Linear range from", record.range_min, None, unit),
        ValueRow("Linear range to", record.range_max, None, unit),
        ValueRow("Nonlinearity", c.nonlinearity_pct_fs, None, "% FS", None,
                 judged.outcomes.get("nonlinearity_pct_fs"), limit("nonlinearity_pct_fs")),
        ValueRow("Asymmetry S+/S−", record.asymmetry_pct, record.asymmetry_stderr, "%", None,
                 judged.outcomes.get("asymmetry_pct"), limit("asymmetry_pct")),
    ]
    if record.bias is not None:
        rows.append(ValueRow("Bias at datasheet zero", record.bias.value, record.bias.stderr,
                             record.bias.unit))
    if record.gain_ratio_440_2000 is not None:
        gain = record.gain_ratio_440_2000
        rows.append(ValueRow("Gain ratio 440/2000", gain.value, gain.stderr, ""))
    if record.cross_axis_pct is not None:
        cross = record.cross_axis_pct
        rows.append(ValueRow("Cross-axis response", cross.value, cross.stderr, "%"))
    if record.noise is not None:
        noise = record.noise
        rows.append(ValueRow("Random walk (τ = 1 s)", noise.random_walk, None,
                             noise.random_walk_unit))
        rows.append(ValueRow("Bias instability", noise.bias_instability, None,
                             noise.bias_instability_unit))
    return rows


@dataclass
class DetailPage:
    run: Run
    outcome: str
    tabs: list[JudgedCalibration]            # the newest version of each channel
    selected: JudgedCalibration | None
    versions: list[JudgedCalibration] = field(default_factory=list)  # of the selected channel
    values: list[ValueRow] = field(default_factory=list)
    response_figure: Markup | None = None
    residual_figure: Markup | None = None
    verdict: verification.Verdict | None = None       # of a verification run
    references: list[RunReference] | None = None      # the reference equipment it used


def _load_run(session: Session, run_id: int) -> Run:
    run = session.scalar(select(Run).where(Run.id == run_id).options(
        selectinload(Run.calibrations), selectinload(Run.device), selectinload(Run.station)))
    return run if run is not None else runs.get_run(session, run_id)  # NotFound


def detail_page(session: Session, run_id: int, calibration_id: int | None) -> DetailPage:
    run = _load_run(session, run_id)
    limit_set = load_limits(session)
    latest = sorted(latest_versions(run.calibrations), key=display_order)
    tabs = [judge_calibration(c, limit_set) for c in latest]
    page = DetailPage(run, run_outcome(run, limit_set), tabs, None)
    page.references = equipment.run_references(session, run.id)
    if run.kind == "verification":
        page.verdict = verification.verdict(session, run.id)
    chosen = next((c for c in run.calibrations if c.id == calibration_id), None) or \
        (latest[0] if latest else None)
    if chosen is None:
        return page
    page.selected = judge_calibration(chosen, limit_set)
    page.versions = [judge_calibration(c, limit_set) for c in run.calibrations
                     if c.channel == chosen.channel]
    page.values = value_rows(page.selected, limit_set)
    page.response_figure = charts.figure_json(charts.response_curve(chosen.record))
    page.residual_figure = charts.figure_json(charts.residuals(chosen.record))
    return page

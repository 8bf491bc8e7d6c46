"""Page query for a unit: every run and calibration, trends with limits, and which is current;
when it falls due for recalibration, its certificates, and its verification runs' verdicts."""
from __future__ import annotations

from dataclasses import dataclass, field

from markupsafe import Markup
from sqlalchemy.orm import Session

from app.contracts.channels import CHANNEL_NAMES
from app.models import Device, Run, UnitCalibration
from app.pages import charts
from app.pages.outcomes import (
    JudgedCalibration,
    display_order,
    judge_calibration,
    latest_versions,
    role,
    run_outcome,
)
from app.services import (
    Invalid,
    NotFound,
    calibrations,
    devices,
    equipment,
    intervals,
    unit_calibrations,
    verification,
)
from app.services.limits import LimitBook, load_limits
from app.services.unit_calibrations import PlanState

TREND_QUANTITIES = (("zero_offset_lsb", "zero_offset_stderr", "zero offset (lsb)"),
                    ("sensitivity", "sensitivity_stderr", "sensitivity (lsb per unit)"))


@dataclass
class RunRow:
    run: Run
    outcome: str
    calibrations: list[JudgedCalibration]   # every version, by channel then version


@dataclass
class DevicePage:
    device: Device
    runs: list[RunRow]
    current_ids: set[int]
    current: list[JudgedCalibration]          # the approved values in force, by channel
    channels: list[str]
    channel: str | None
    trend_figures: list[tuple[str, str, Markup]] = field(default_factory=list)  # id, title, json
    due: intervals.UnitDue | None = None      # None: nothing approved yet
    verdicts: dict[int, verification.Verdict] = field(default_factory=dict)  # by run id
    plan: PlanState | None = None             # None: the device model has no plan
    plan_channels: list[str] = field(default_factory=list)   # rows of the completeness matrix
    unit_calibrations: list[UnitCalibration] = field(default_factory=list)   # newest first


def _trend_points(runs: list[Run], channel: str, value_key: str, stderr_key: str,
                  limit_book: LimitBook) -> list[dict]:
    """The newest version of `channel` from each run, oldest run first."""
    points = []
    for run in sorted(runs, key=lambda r: (r.created_at, r.id)):
        for calibration in latest_versions(run.calibrations):
            if calibration.channel != channel:
                continue
            value = getattr(calibration, value_key)
            points.append({
                "at": calibration.created_at, "run": f"run {run.id}", "value": value,
                "stderr": getattr(calibration, stderr_key),
                "outcome": limit_book.version(calibration.limits_version).judge(
                    channel, value_key, value, role(calibration), run.device.model),
                "label": f"run {run.id} v{calibration.version} · {calibration.qa_state}"})
    return points


def _current_ids(session: Session, serial: str) -> set[int]:
    try:
        return {c.id for c in calibrations.current_for_device(session, serial)[1]}
    except NotFound:
        return set()


def device_page(session: Session, serial: str, channel: str | None) -> DevicePage:
    """Raises NotFound for a serial never tested (or Invalid for a malformed one)."""
    device, runs = devices.device_history(session, serial)
    limit_set = load_limits(session)
    rows = [RunRow(run, run_outcome(run, limit_set),
                   [judge_calibration(c, limit_set) for c in
                    sorted(run.calibrations, key=lambda c: (display_order(c), c.version))])
            for run in runs]
    channels = list(dict.fromkeys(c.channel for c in sorted(
        (c for run in runs for c in run.calibrations), key=display_order)))
    chosen = channel if channel in channels else (channels[0] if channels else None)
    current_ids = _current_ids(session, device.serial)
    current = sorted((j for row in rows for j in row.calibrations
                      if j.calibration.id in current_ids), key=lambda j: j.calibration.channel)
    page = DevicePage(device, rows, current_ids, current, channels, chosen)
    if current:
        page.due = intervals.unit_due(session, device, [j.calibration for j in current],
                                      equipment.today())
    page.verdicts = {run.id: verification.verdict(session, run.id) for run in runs
                     if run.kind == "verification"}
    try:
        page.plan = unit_calibrations.plan_state(session, device)
    except Invalid:
        page.plan = None
    if page.plan is not None:
        informed = {c for item in page.plan.plan.items for c in item.calibrates}
        page.plan_channels = [c for c in CHANNEL_NAMES if c in informed]
        page.unit_calibrations = unit_calibrations.list_for_device(session, device.serial)
    if chosen:
        chosen_role = next(role(c) for run in runs for c in run.calibrations
                           if c.channel == chosen)
        for value_key, stderr_key, title in TREND_QUANTITIES:
            figure = charts.trend(_trend_points(runs, chosen, value_key, stderr_key, limit_set),
                                  title, limit_set.find(chosen, value_key, chosen_role,
                                                        device.model))
            page.trend_figures.append((f"trend-{value_key}", title, charts.figure_json(figure)))
    return page


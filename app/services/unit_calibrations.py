"""Unit calibrations: one model per unit from its plan's runs, reviewed by QA as a whole.

A unit calibration is immutable and versioned per device; a QA decision is an appended
review event (the `qa_state` column caches the latest, as for per-channel calibrations).
The one **in force** at a time D is the unit calibration whose latest review event up to D
approved it, the most recently approved if several (`in_force`). Per-channel calibrations
stay as they are: the history of each run, and the source of range and linearity.

Completeness (`plan_state`): per item of the device model's plan (app.contracts.plan),
"missing" (no completed calibration or re-run run satisfies it), "captured", or "approved"
(a run satisfying it is in the unit calibration in force). A new unit calibration is computed
when a run completes the plan or adds to a complete one (`after_run`), or on request
(`compute`); an incomplete plan is refused with what is missing, never fitted in part.
"""
from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.calibration.unit import IncompleteUnit, UnitFitError, fit_unit
from app.contracts.calibration import ChannelCalibration
from app.contracts.plan import CalibrationPlan, PlanItem, plan_for
from app.contracts.rundir import RunData
from app.models import (
    Calibration,
    Device,
    Run,
    UnitCalibration,
    UnitCalibrationReview,
    as_utc,
    utcnow,
)
from app.services import Conflict, Invalid, NotFound, audit, calibrations, devices
from app.services import runs as runs_service
from app.services.calibrations import CALIBRATING_KINDS

ITEM_STATES = ("missing", "captured", "approved")


@dataclass(frozen=True)
class ItemState:
    item: PlanItem
    state: str                   # one of ITEM_STATES
    run_ids: tuple[int, ...]     # the completed runs that satisfy it


@dataclass(frozen=True)
class PlanState:
    plan: CalibrationPlan
    items: tuple[ItemState, ...]
    in_force: UnitCalibration | None

    @property
    def complete(self) -> bool:
        return all(i.state != "missing" for i in self.items)

    @property
    def missing(self) -> tuple[PlanItem, ...]:
        return tuple(i.item for i in self.items if i.state == "missing")

    @property
    def next_item(self) -> PlanItem | None:
        return self.missing[0] if self.missing else None

    def cell(self, channel: str, item: ItemState) -> str | None:
        """The completeness matrix: this item's state for this channel, None if unrelated."""
        return item.state if channel in item.item.calibrates else None


def _plan(device: Device) -> CalibrationPlan:
    try:
        return plan_for(device.model)
    except ValueError as exc:
        raise Invalid(f"device {device.serial}: {exc}") from None


def _calibrating_runs(session: Session, device: Device) -> list[Run]:
    return list(session.scalars(
        select(Run).where(Run.device_id == device.id, Run.status == "completed",
                          Run.kind.in_(CALIBRATING_KINDS)).order_by(Run.id)))


def plan_state(session: Session, device: Device, at: datetime | None = None) -> PlanState:
    plan = _plan(device)
    runs = _calibrating_runs(session, device)
    current = in_force_or_none(session, device, at)
    approved = set(current.run_ids) if current is not None else set()
    coverage = plan.coverage([(r.id, r.profile_snapshot["stimulus"], r.profile_name,
                               r.orientation) for r in runs])
    items = []
    for item in plan.items:
        ids = coverage[item.key]
        state = ("approved" if approved & set(ids) else "captured") if ids else "missing"
        items.append(ItemState(item, state, ids))
    return PlanState(plan, tuple(items), current)


def _run_data(session: Session, run: Run) -> RunData:
    data = runs_service.load_run_data(session, run.id)
    # The record names the server's run ids; the agent's own id stays in the run's header.
    return RunData(data.path, {**data.header, "run_id": str(run.id),
                               "profile": run.profile_name, "orientation": run.orientation},
                   data.channels, data.steps)


def _records(run: Run) -> list[ChannelCalibration]:
    newest: dict[str, Calibration] = {}
    for calibration in run.calibrations:
        if calibration.version > getattr(newest.get(calibration.channel), "version", 0):
            newest[calibration.channel] = calibration
    return [c.record for c in newest.values()]


def compute(session: Session, serial: str, user: str) -> UnitCalibration:
    """A new version of the unit's model from every completed run its plan uses."""
    device = devices.get_device(session, serial)
    state = plan_state(session, device)
    if not state.complete:
        raise Conflict(f"device {device.serial}: incomplete: needs "
                       + "; ".join(item.need for item in state.missing))
    used = sorted({rid for item in state.items for rid in item.run_ids})
    runs = [session.get(Run, rid) for rid in used]
    try:
        record = fit_unit([_run_data(session, r) for r in runs if r is not None],
                          {str(r.id): _records(r) for r in runs if r is not None}, state.plan)
    except IncompleteUnit as exc:
        raise Conflict(f"device {device.serial}: {exc}") from None
    except UnitFitError as exc:
        raise Invalid(f"device {device.serial}: {exc}") from None
    version = (session.scalar(select(func.max(UnitCalibration.version))
                              .where(UnitCalibration.device_id == device.id)) or 0) + 1
    row = UnitCalibration(device_id=device.id, version=version, plan=record.plan,
                          algorithm_version=record.algorithm_version, run_ids=used,
                          flag_count=len(record.flags), record=record.to_dict(),
                          created_by=user, qa_state="pending")
    session.add(row)
    session.flush()
    audit.record(session, user, "unit-calibration", f"unit-calibration:{row.id}",
                 {"device": device.serial, "version": version, "runs": used,
                  "flags": len(record.flags)})
    return row


def after_run(session: Session, run: Run) -> UnitCalibration | None:
    """A new version when this completed run makes the plan complete or adds to it."""
    device = run.device
    try:
        state = plan_state(session, device)
    except Invalid:
        return None   # a device model without a plan has no unit calibration
    if not state.complete or not any(run.id in i.run_ids for i in state.items):
        return None
    try:
        return compute(session, device.serial, "server")
    except (Invalid, Conflict) as exc:
        audit.record(session, "server", "unit-calibration", f"device:{device.serial}",
                     {"error": exc.message, "run": run.id})
        return None


def get(session: Session, unit_calibration_id: int) -> UnitCalibration:
    row = session.get(UnitCalibration, unit_calibration_id)
    if row is None:
        raise NotFound(f"no unit calibration with id {unit_calibration_id}")
    return row


def list_for_device(session: Session, serial: str) -> list[UnitCalibration]:
    device = devices.get_device(session, serial)
    return list(session.scalars(select(UnitCalibration).where(
        UnitCalibration.device_id == device.id).order_by(UnitCalibration.version.desc())))


def review(session: Session, unit_calibration_id: int, state: str, reviewer: str,
           comment: str | None) -> UnitCalibrationReview:
    """QA approves or rejects the unit calibration as a whole (an appended event)."""
    reviewer = calibrations.begin_review(session, state, reviewer)
    row = get(session, unit_calibration_id)
    if row.qa_state == state:
        raise Conflict(f"unit calibration {unit_calibration_id} is already {state}")
    event = UnitCalibrationReview(unit_calibration_id=row.id, state=state,
                                  reviewer=reviewer, comment=comment,
                                  created_at=utcnow())
    session.add(event)
    row.qa_state = state
    session.flush()
    audit.record(session, reviewer, "review", f"unit-calibration:{row.id}",
                 {"state": state, "comment": comment, "review_id": event.id})
    return event


def approved_at(row: UnitCalibration, at: datetime | None = None) -> datetime | None:
    """When the decision in force at `at` (default now) approved it; None if it was not."""
    events = [e for e in row.reviews if at is None or as_utc(e.created_at) <= at]
    if not events or events[-1].state != "approved":
        return None
    return as_utc(events[-1].created_at)


def in_force_or_none(session: Session, device: Device,
                     at: datetime | None = None) -> UnitCalibration | None:
    rows = session.scalars(select(UnitCalibration).where(
        UnitCalibration.device_id == device.id))
    dated = [(approved_at(r, at), r) for r in rows]
    approved = [(when, r) for when, r in dated if when is not None]
    return max(approved, key=lambda pair: (pair[0], pair[1].version))[1] if approved else None


def in_force(session: Session, serial: str,
             at: datetime | None = None) -> tuple[UnitCalibration, PlanState]:
    """The unit calibration in force at `at` (default now), with the plan's completeness."""
    device = devices.get_device(session, serial)
    state = plan_state(session, device, at)
    if state.in_force is None:
        when = f" on {at.isoformat()}" if at is not None else ""
        why = ("incomplete: needs " + "; ".join(i.need for i in state.missing)
               if state.missing else "a QA reviewer must approve one")
        raise NotFound(f"device {device.serial!r} had no approved unit calibration{when}: "
                       f"{why}")
    return state.in_force, state

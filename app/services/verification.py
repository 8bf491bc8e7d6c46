"""Verification runs that verify: a fresh fit compared with the unit's calibration in force.

When a verification run is analysed (or re-analysed), each of its aligned channels' fresh
calibration is compared, quantity by quantity (VERIFIED_QUANTITIES), with the calibration in
force for that channel (services/calibrations.py `current_for_device`: approved, of the newest
calibrating run) at the time of the analysis. The acceptance limit that applies to the
channel and quantity (the version the fresh calibration was judged by) says how:
- "uncertainty": pass when |measured - in force| <= the combined expanded uncertainty,
  sqrt(U_measured^2 + U_in_force^2) with U = k * u (services/uncertainty.py);
- "tolerance": pass when |measured - in force| <= the limit's `verify_tolerance`, in its units.
No limit: the uncertainty criterion. Outcome "none" when there is nothing to compare with (no
calibration in force for the channel) or no stated uncertainty; it is never a pass.

Results are stored (one row per fresh calibration and quantity, with the reference calibration
it used) and never touch the values in force: a verification run is not a calibrating run.
"""
from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import Calibration, Run, VerificationResult
from app.services import uncertainty
from app.services.limits import FAIL, NO_LIMIT, PASS, load_version

VERIFIED_QUANTITIES = ("sensitivity", "zero_offset_lsb")
UNCERTAINTY, TOLERANCE = "uncertainty", "tolerance"


def _compare(fresh: Calibration, reference: Calibration | None, quantity: str,
             criterion: str, tolerance: float | None) -> tuple[float | None, str]:
    """(allowed difference, outcome)."""
    if reference is None:
        return None, NO_LIMIT
    measured, in_force = getattr(fresh, quantity), getattr(reference, quantity)
    if criterion == TOLERANCE:
        allowed = tolerance
    else:
        allowed = uncertainty.combined(uncertainty.expanded(fresh.record, quantity),
                                       uncertainty.expanded(reference.record, quantity))
    if allowed is None or measured is None or in_force is None:
        return allowed, NO_LIMIT
    return allowed, PASS if abs(measured - in_force) <= allowed else FAIL


def verify(session: Session, run: Run, fresh: list[Calibration],
           in_force: list[Calibration]) -> list[VerificationResult]:
    """Store the comparison of `fresh` (this run's new versions) with `in_force`."""
    by_channel = {c.channel: c for c in in_force}
    results = []
    for calibration in fresh:
        if calibration.role != "aligned":
            continue
        limit_set = load_version(session, calibration.limits_version)
        reference = by_channel.get(calibration.channel)
        for quantity in VERIFIED_QUANTITIES:
            limit = limit_set.find(calibration.channel, quantity, "aligned", run.device.model)
            criterion = limit.verify_by if limit is not None else UNCERTAINTY
            allowed, outcome = _compare(calibration, reference, quantity, criterion,
                                        limit.verify_tolerance if limit is not None else None)
            result = VerificationResult(
                run_id=run.id, calibration_id=calibration.id,
                reference_calibration_id=reference.id if reference is not None else None,
                channel=calibration.channel, quantity=quantity, criterion=criterion,
                measured=getattr(calibration, quantity),
                reference=getattr(reference, quantity) if reference is not None else None,
                allowed=allowed, outcome=outcome, limits_version=calibration.limits_version)
            session.add(result)
            results.append(result)
    session.flush()
    return results


@dataclass(frozen=True)
class Verdict:
    outcome: str                         # pass | fail | none
    results: list[VerificationResult]    # of the run's newest calibration versions


def verdict(session: Session, run_id: int) -> Verdict:
    """The run's verification by its newest calibration of each channel: fail if any
    quantity fails, pass if every one passes, none if nothing could be compared."""
    rows = list(session.scalars(
        select(VerificationResult).join(Calibration,
                                        Calibration.id == VerificationResult.calibration_id)
        .where(VerificationResult.run_id == run_id)
        .order_by(VerificationResult.channel, Calibration.version.desc(),
                  VerificationResult.quantity)))
    newest: dict[str, int] = {}
    for row in rows:
        newest.setdefault(row.channel, row.calibration_id)
    latest = [r for r in rows if newest[r.channel] == r.calibration_id]
    outcomes = {r.outcome for r in latest}
    outcome = FAIL if FAIL in outcomes else PASS if outcomes == {PASS} else NO_LIMIT
    return Verdict(outcome, latest)

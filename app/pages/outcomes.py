"""Pass / marginal / fail of calibrations and runs, from the structured limits: each
calibration by the limits version it recorded, for its unit's device model.

A run's outcome keeps a turntable fault or an operator abort apart from a bad unit, so yield
figures stay honest: "aborted" and "error" are outcomes of their own, never "fail".
"""
from __future__ import annotations

from dataclasses import dataclass

from app.contracts.channels import CHANNEL_NAMES
from app.models import Calibration, Run
from app.services.limits import ALIGNED, NO_LIMIT, QUANTITIES, LimitBook, worst


def role(calibration: Calibration) -> str:
    """"aligned" or "cross-axis", as the engine decided for the channel."""
    return calibration.role or ALIGNED


def display_order(calibration: Calibration) -> tuple:
    """Aligned channels first, then in the WIMU's channel order (the 440 output before 2000)."""
    name = calibration.channel
    return (role(calibration) != ALIGNED,
            CHANNEL_NAMES.index(name) if name in CHANNEL_NAMES else len(CHANNEL_NAMES), name)


def calibration_values(calibration: Calibration) -> dict[str, float | None]:
    values = {q: getattr(calibration, q, None) for q in QUANTITIES}
    values["asymmetry_pct"] = calibration.record.asymmetry_pct
    return values


@dataclass(frozen=True)
class JudgedCalibration:
    calibration: Calibration
    outcomes: dict[str, str]   # quantity -> outcome

    @property
    def outcome(self) -> str:
        return worst(self.outcomes.values())


def device_model(calibration: Calibration) -> str | None:
    return calibration.run.device.model


def judge_calibration(calibration: Calibration, limits: LimitBook) -> JudgedCalibration:
    return JudgedCalibration(calibration, limits.version(calibration.limits_version).judge_values(
        calibration.channel, calibration_values(calibration), role(calibration),
        device_model(calibration)))


def latest_versions(calibrations: list[Calibration]) -> list[Calibration]:
    """The newest version of each channel, by channel name."""
    latest: dict[str, Calibration] = {}
    for calibration in calibrations:
        if calibration.channel not in latest or \
                calibration.version > latest[calibration.channel].version:
            latest[calibration.channel] = calibration
    return [latest[channel] for channel in sorted(latest)]


def run_outcome(run: Run, limit_set: LimitBook) -> str:
    """queued | running | aborted | error | pass | marginal | fail | none (nothing judged)."""
    if run.status != "completed":
        return run.status
    judged = [judge_calibration(c, limit_set).outcome for c in latest_versions(run.calibrations)]
    return worst(judged) if judged else NO_LIMIT

"""Yield and process capability (Cp, Cpk) per device model, channel and quantity over a period.

The population: every completed calibrating run (calibration or re-run, not verification)
created in [start, end), and of each its newest version of each aligned channel; aborted and
errored runs are not in it (a turntable fault is not a bad unit). Each value is judged by one
limits version for the whole population (the current one unless asked), so every unit meets
the same specification; the version is stated with the figures.

Per (model, channel, quantity) with n values, mean m and sample standard deviation s (n - 1):
- yield = (pass + marginal) / n: inside [low, high]; marginal is reported apart as well;
- Cp = (high - low) / (6 s), when both bounds exist;
- Cpk = min(high - m, m - low) / (3 s) over the bounds that exist (one-sided limits: the one).
Per (model, channel) the yield counts a calibration as good when none of its judged
quantities fails (marginal among them counted apart). Cp and Cpk are None when s is 0 or
there are fewer than two values, and every figure is None where no limit applies. A unit of
unknown model is under "(unknown)".
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import UTC, date, datetime, time

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, selectinload

from app.models import Calibration, Device, Run
from app.services import Invalid
from app.services.calibrations import CALIBRATING_KINDS
from app.services.limits import (
    FAIL,
    MARGINAL,
    NO_LIMIT,
    PASS,
    current_version,
    judge,
    load_version,
)

UNKNOWN_MODEL = "(unknown)"
CAPABILITY_QUANTITIES = ("sensitivity", "zero_offset_lsb", "nonlinearity_pct_fs")
CSV_FIELDS = ("device_model", "channel", "quantity", "units", "limits_version", "low", "high",
              "n", "mean", "std", "cp", "cpk", "pass", "marginal", "fail", "yield",
              "period_start", "period_end")


@dataclass(frozen=True)
class QuantityCapability:
    device_model: str
    channel: str
    quantity: str
    units: str | None
    low: float | None
    high: float | None
    band: float                   # the limit's marginal band (0 without a limit)
    values: tuple[float, ...]
    outcomes: tuple[str, ...]     # per value, same order

    @property
    def n(self) -> int:
        return len(self.values)

    @property
    def mean(self) -> float | None:
        return float(np.mean(self.values)) if self.values else None

    @property
    def std(self) -> float | None:
        return float(np.std(self.values, ddof=1)) if self.n > 1 else None

    def count(self, outcome: str) -> int:
        return sum(1 for o in self.outcomes if o == outcome)

    @property
    def judged(self) -> bool:
        return self.low is not None or self.high is not None

    @property
    def yield_fraction(self) -> float | None:
        if not self.judged or not self.n:
            return None
        return (self.count(PASS) + self.count(MARGINAL)) / self.n

    @property
    def cp(self) -> float | None:
        s = self.std
        if self.low is None or self.high is None or not s:
            return None
        return (self.high - self.low) / (6.0 * s)

    @property
    def cpk(self) -> float | None:
        s, m = self.std, self.mean
        if not self.judged or not s or m is None:
            return None
        sides = [b for b in ((self.high - m) if self.high is not None else None,
                             (m - self.low) if self.low is not None else None) if b is not None]
        return min(sides) / (3.0 * s)


@dataclass(frozen=True)
class ChannelYield:
    device_model: str
    channel: str
    n: int
    good: int          # no judged quantity failed (marginal ones included)
    marginal: int      # good, with at least one quantity marginal
    failed: int

    @property
    def yield_fraction(self) -> float | None:
        return self.good / self.n if self.n else None


@dataclass(frozen=True)
class Capability:
    start: date
    end: date                     # exclusive
    limits_version: int
    quantities: list[QuantityCapability]
    channels: list[ChannelYield]

    def csv_rows(self) -> list[dict]:
        return [{"device_model": q.device_model, "channel": q.channel, "quantity": q.quantity,
                 "units": q.units, "limits_version": self.limits_version, "low": q.low,
                 "high": q.high, "n": q.n, "mean": q.mean, "std": q.std, "cp": q.cp,
                 "cpk": q.cpk, "pass": q.count(PASS), "marginal": q.count(MARGINAL),
                 "fail": q.count(FAIL), "yield": q.yield_fraction,
                 "period_start": self.start.isoformat(), "period_end": self.end.isoformat()}
                for q in self.quantities]


def _population(session: Session, start: date, end: date,
                model: str | None) -> list[Calibration]:
    """The newest version of each aligned channel of each completed calibrating run."""
    statement = (
        select(Calibration).join(Run, Run.id == Calibration.run_id)
        .join(Device, Device.id == Run.device_id)
        .where(Run.kind.in_(CALIBRATING_KINDS), Run.status == "completed",
               Calibration.role == "aligned",
               Run.created_at >= datetime.combine(start, time.min, tzinfo=UTC),
               Run.created_at < datetime.combine(end, time.min, tzinfo=UTC))
        .options(selectinload(Calibration.run).selectinload(Run.device))
        .order_by(Calibration.run_id, Calibration.channel, Calibration.version.desc()))
    if model is not None:
        statement = statement.where(Device.model.is_(None) if model == UNKNOWN_MODEL
                                    else Device.model == model)
    newest: dict[tuple[int, str], Calibration] = {}
    for calibration in session.scalars(statement):
        newest.setdefault((calibration.run_id, calibration.channel), calibration)
    return list(newest.values())


def capability(session: Session, start: date, end: date, *, model: str | None = None,
               limits_version: int | None = None) -> Capability:
    """Yield and capability of the calibrations of units of `model` (None: every model,
    each apart) whose runs were created from `start` up to, not including, `end`."""
    if end <= start:
        raise Invalid(f"period {start} to {end}: expected the end after the start")
    limit_set = load_version(session, limits_version or current_version(session))
    if limits_version and not limit_set.limits:
        raise Invalid(f"limits version {limits_version}: no such version")
    groups: dict[tuple[str, str], list[Calibration]] = {}
    for calibration in _population(session, start, end, model):
        key = (calibration.run.device.model or UNKNOWN_MODEL, calibration.channel)
        groups.setdefault(key, []).append(calibration)
    quantities, channels = [], []
    for (device_model, channel), members in sorted(groups.items()):
        model_name = None if device_model == UNKNOWN_MODEL else device_model
        failed: set[int] = set()
        marginal: set[int] = set()
        for quantity in CAPABILITY_QUANTITIES:
            limit = limit_set.find(channel, quantity, "aligned", model_name)
            values = [(c.id, getattr(c, quantity)) for c in members]
            values = [(i, v) for i, v in values if v is not None and math.isfinite(v)]
            outcomes = tuple(judge(v, limit) for _, v in values)
            failed |= {i for (i, _), o in zip(values, outcomes, strict=True) if o == FAIL}
            marginal |= {i for (i, _), o in zip(values, outcomes, strict=True) if o == MARGINAL}
            quantities.append(QuantityCapability(
                device_model, channel, quantity, limit.units if limit else None,
                limit.low if limit else None, limit.high if limit else None,
                (limit.marginal_band or 0.0) if limit else 0.0, tuple(v for _, v in values),
                outcomes if limit else tuple(NO_LIMIT for _ in values)))
        channels.append(ChannelYield(device_model, channel, len(members),
                                     len(members) - len(failed), len(marginal - failed),
                                     len(failed)))
    return Capability(start, end, limit_set.version, quantities, channels)


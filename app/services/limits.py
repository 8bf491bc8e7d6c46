"""Acceptance limits as data: low, high, units and a marginal band per sensor kind and channel.

Hardware-test systems store limits as fields, not as a string like '0 <= x <= 1' that every
reader must parse; a marginal band inside the limits warns of drift before a unit fails.

A limit applies to one calibrated quantity (a `Calibration` column or `result` key, e.g.
`sensitivity`) of the channels of one sensor kind whose name matches `channel_glob` (fnmatch:
`gyro_*_440`), in the role the engine gave the channel: `aligned` (its sensing axis on the
stimulus) or `any` (also the cross-axis channels, whose sensitivity is near zero by design, so
only quantities like the zero offset are limited for them). Where several limits match a
channel, the longest glob wins: it is the more specific one (`gyro_x_440` over `gyro_*_440` over
`*`).

Outcome of a value v against [low, high] with band b (either bound may be open):
fail outside [low, high]; marginal inside but within b of a bound; pass otherwise; "none"
when no limit applies or the value is missing.
"""
from __future__ import annotations

from dataclasses import dataclass
from fnmatch import fnmatchcase

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.contracts.channels import CHANNELS
from app.models import LIMIT_ROLES, AcceptanceLimit

PASS, MARGINAL, FAIL, NO_LIMIT = "pass", "marginal", "fail", "none"
# Worst first: a calibration's outcome is its worst quantity's.
OUTCOME_SEVERITY = {FAIL: 3, MARGINAL: 2, PASS: 1, NO_LIMIT: 0}
# The quantities a limit may name, in the order pages show them.
QUANTITIES = ("zero_offset_lsb", "sensitivity", "nonlinearity_pct_fs", "asymmetry_pct")
CHANNEL_KIND = {name: kind for name, kind, _unit in CHANNELS}
ALIGNED, ANY = LIMIT_ROLES


def judge(value: float | None, limit: AcceptanceLimit | None) -> str:
    if limit is None or value is None:
        return NO_LIMIT
    if (limit.low is not None and value < limit.low) or \
            (limit.high is not None and value > limit.high):
        return FAIL
    band = limit.marginal_band or 0.0
    if (limit.low is not None and value < limit.low + band) or \
            (limit.high is not None and value > limit.high - band):
        return MARGINAL
    return PASS


def worst(outcomes) -> str:
    return max(outcomes, key=OUTCOME_SEVERITY.__getitem__, default=NO_LIMIT)


@dataclass(frozen=True)
class LimitSet:
    """All limits, loaded once per page so judging many values costs no further queries."""

    limits: tuple[AcceptanceLimit, ...]

    def find(self, channel: str, quantity: str, role: str = ALIGNED) -> AcceptanceLimit | None:
        kind = CHANNEL_KIND.get(channel)
        matching = [lim for lim in self.limits
                    if lim.sensor_kind == kind and lim.quantity == quantity
                    and (lim.role == ANY or lim.role == role)
                    and fnmatchcase(channel, lim.channel_glob)]
        return max(matching, key=lambda lim: len(lim.channel_glob), default=None)

    def judge(self, channel: str, quantity: str, value: float | None,
              role: str = ALIGNED) -> str:
        return judge(value, self.find(channel, quantity, role))

    def judge_values(self, channel: str, values: dict[str, float | None],
                     role: str = ALIGNED) -> dict[str, str]:
        """Outcome per quantity in QUANTITIES that `values` holds."""
        return {q: self.judge(channel, q, values.get(q), role)
                for q in QUANTITIES if q in values}


def load_limits(session: Session) -> LimitSet:
    return LimitSet(tuple(session.scalars(
        select(AcceptanceLimit).order_by(AcceptanceLimit.sensor_kind,
                                         AcceptanceLimit.channel_glob,
                                         AcceptanceLimit.quantity,
                                         AcceptanceLimit.role))))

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

A limit may also be for one device model (`device_model`, an fnmatch glob on the unit's
model; "*" is every model, and a unit of unknown model matches only "*"). A model-specific
limit beats a general one, then the longer channel glob wins.

Limits are versioned: every edit in the browser stores a whole new version
(app/services/limit_edits.py), and each calibration records the version it was judged by
(`Calibration.limits_version`), so its outcome never changes under it; a re-analysis is judged
by the version current when it is made. `load_limits` gives a `LimitBook`: the current version
for new judgements, and any earlier one on demand.

Outcome of a value v against [low, high] with band b (either bound may be open):
fail outside [low, high]; marginal inside but within b of a bound; pass otherwise; "none"
when no limit applies or the value is missing.
"""
from __future__ import annotations

from dataclasses import dataclass
from fnmatch import fnmatchcase

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.contracts.channels import CHANNELS
from app.models import LIMIT_ROLES, AcceptanceLimit, LimitVersion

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
    """The limits of one version, loaded once so judging many values costs no further queries."""

    version: int
    limits: tuple[AcceptanceLimit, ...]

    def find(self, channel: str, quantity: str, role: str = ALIGNED,
             device_model: str | None = None) -> AcceptanceLimit | None:
        kind = CHANNEL_KIND.get(channel)
        matching = [lim for lim in self.limits
                    if lim.sensor_kind == kind and lim.quantity == quantity
                    and (lim.role == ANY or lim.role == role)
                    and fnmatchcase(channel, lim.channel_glob)
                    and (lim.device_model == "*" or (
                        device_model is not None and fnmatchcase(device_model,
                                                                 lim.device_model)))]
        return max(matching, key=lambda lim: (lim.device_model != "*", len(lim.device_model),
                                              len(lim.channel_glob)), default=None)

    def judge(self, channel: str, quantity: str, value: float | None,
              role: str = ALIGNED, device_model: str | None = None) -> str:
        return judge(value, self.find(channel, quantity, role, device_model))

    def judge_values(self, channel: str, values: dict[str, float | None],
                     role: str = ALIGNED, device_model: str | None = None) -> dict[str, str]:
        """Outcome per quantity in QUANTITIES that `values` holds."""
        return {q: self.judge(channel, q, values.get(q), role, device_model)
                for q in QUANTITIES if q in values}


def current_version(session: Session) -> int:
    return session.scalar(select(func.max(LimitVersion.version))) or 1


def load_version(session: Session, version: int) -> LimitSet:
    return LimitSet(version, tuple(session.scalars(
        select(AcceptanceLimit).where(AcceptanceLimit.version == version)
        .order_by(AcceptanceLimit.sensor_kind, AcceptanceLimit.channel_glob,
                  AcceptanceLimit.quantity, AcceptanceLimit.role,
                  AcceptanceLimit.device_model))))


class LimitBook:
    """The current limits (`find`, `judge`, `judge_values` use them) and, on demand, the
    version any stored calibration was judged by (`version(n)`), each loaded once."""

    def __init__(self, session: Session) -> None:
        self._session = session
        self.current = load_version(session, current_version(session))
        self._versions = {self.current.version: self.current}

    def version(self, version: int | None) -> LimitSet:
        if version is None:
            return self.current
        if version not in self._versions:
            self._versions[version] = load_version(self._session, version)
        return self._versions[version]

    @property
    def limits(self) -> tuple[AcceptanceLimit, ...]:
        return self.current.limits

    def find(self, channel: str, quantity: str, role: str = ALIGNED,
             device_model: str | None = None) -> AcceptanceLimit | None:
        return self.current.find(channel, quantity, role, device_model)

    def judge(self, channel: str, quantity: str, value: float | None,
              role: str = ALIGNED, device_model: str | None = None) -> str:
        return self.current.judge(channel, quantity, value, role, device_model)


def load_limits(session: Session) -> LimitBook:
    return LimitBook(session)

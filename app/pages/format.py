"""How numbers, times and durations are written on the pages (Jinja2 filters)."""
from __future__ import annotations

import math
from datetime import UTC, datetime

MISSING = "\u2014"  # an em dash: visibly "no value", never mistaken for zero
# Uncertainties are quoted to two significant figures, and the value to the same decimal place.
UNCERTAINTY_SIGNIFICANT_FIGURES = 2


def _decimals_for(uncertainty: float) -> int:
    exponent = math.floor(math.log10(abs(uncertainty)))
    return max(0, UNCERTAINTY_SIGNIFICANT_FIGURES - 1 - exponent)


def num(value: float | None, decimals: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return MISSING
    return f"{value:.{decimals}f}"  # no grouping: 2218.648 reads as one number at a distance


def significant(value: float | None, figures: int = 7) -> str:
    """A quoted figure as published (2211.84, 3.719168), without padding zeros."""
    return MISSING if value is None else f"{value:.{figures}g}"


def plus_minus(value: float | None, uncertainty: float | None, decimals: int = 4) -> str:
    """'2211.27 ± 0.34': the value rounded where its uncertainty's second figure falls."""
    if value is None:
        return MISSING
    if uncertainty is None or not math.isfinite(uncertainty) or uncertainty == 0:
        return num(value, decimals)
    places = _decimals_for(uncertainty)
    return f"{num(value, places)} \u00b1 {num(uncertainty, places)}"


def when(moment: datetime | None) -> str:
    if moment is None:
        return MISSING
    if moment.tzinfo is None:  # SQLite hands back naive datetimes; they were stored in UTC
        moment = moment.replace(tzinfo=UTC)
    return moment.astimezone(UTC).strftime("%Y-%m-%d %H:%M UTC")


def duration(seconds: float | None) -> str:
    if seconds is None:
        return MISSING
    seconds = max(0, round(seconds))
    minutes, secs = divmod(seconds, 60)
    return f"{minutes} min {secs:02d} s" if minutes else f"{secs} s"

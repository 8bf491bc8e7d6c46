"""Page queries for the QA pages: yield and Cpk over a period (with its charts and CSV), the
units falling due, and what the dashboard lists as due within 30 days."""
from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from datetime import date, timedelta

from markupsafe import Markup
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import Device, Station
from app.pages import charts, quality_charts
from app.services import capability, equipment, intervals
from app.services.capability import UNKNOWN_MODEL, Capability
from app.services.equipment import DUE_SOON_DAYS

DEFAULT_PERIOD_DAYS = 90


def default_period(today: date) -> tuple[date, date]:
    return today - timedelta(days=DEFAULT_PERIOD_DAYS), today + timedelta(days=1)


def device_models(session: Session) -> list[str]:
    models = session.scalars(select(Device.model).distinct())
    return sorted(m or UNKNOWN_MODEL for m in models)


@dataclass
class QualityPage:
    result: Capability
    model: str | None
    models: list[str]
    channel: str | None
    channels: list[str]
    yield_figure: Markup | None = None
    spread_figures: list[tuple[str, str, Markup]] = field(default_factory=list)


def quality_page(session: Session, start: date, end: date, model: str | None,
                 channel: str | None) -> QualityPage:
    """Raises Invalid for an empty period."""
    models = device_models(session)
    chosen_model = model if model in models else (models[0] if models else None)
    result = capability.capability(session, start, end, model=chosen_model)
    channels = [c.channel for c in result.channels]
    chosen = channel if channel in channels else (channels[0] if channels else None)
    page = QualityPage(result, chosen_model, models, chosen, channels)
    if result.channels:
        page.yield_figure = charts.figure_json(quality_charts.yield_bars(result.channels))
    for quantity in result.quantities:
        if quantity.channel == chosen and quantity.n:
            page.spread_figures.append((f"spread-{quantity.quantity}", quantity.quantity,
                                        charts.figure_json(quality_charts.spread(quantity))))
    return page


def capability_csv(result: Capability) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=capability.CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(result.csv_rows())
    return buffer.getvalue()


@dataclass(frozen=True)
class FallingDue:
    references: list[equipment.EquipmentStatus]
    units: list[intervals.UnitDue]
    outside: list[Station]              # stations with no equipment registered
    within_days: int = DUE_SOON_DAYS


def falling_due(session: Session, on: date) -> FallingDue:
    """What the dashboard lists: equipment and units overdue or due within 30 days."""
    return FallingDue(equipment.falling_due(session, on),
                      intervals.units_due(session, on, DUE_SOON_DAYS),
                      equipment.stations_outside_register(session))

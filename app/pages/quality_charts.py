"""Plotly figures of the QA page: yield per channel, and each quantity's spread against its
limits with Cpk (app/services/capability.py). Styled like app/pages/charts.py."""
from __future__ import annotations

import plotly.graph_objects as go

from app.pages.charts import MARGINAL_BAND, OUTCOME_STYLE, _layout
from app.pages.format import num
from app.services.capability import ChannelYield, QuantityCapability


def yield_bars(channels: list[ChannelYield]) -> go.Figure:
    """Per channel, how many calibrations passed, were marginal and failed (stacked)."""
    figure = go.Figure(layout=_layout("channel", "calibrations", barmode="stack"))
    names = [c.channel for c in channels]
    for label, counts, outcome in (
            ("pass", [c.good - c.marginal for c in channels], "pass"),
            ("marginal", [c.marginal for c in channels], "marginal"),
            ("fail", [c.failed for c in channels], "fail")):
        figure.add_bar(x=names, y=counts, name=label,
                       marker=dict(color=OUTCOME_STYLE[outcome][0],
                                   pattern=dict(shape={"pass": "", "marginal": "/",
                                                       "fail": "x"}[outcome])),
                       hovertemplate=f"%{{x}}: %{{y}} {label}<extra></extra>")
    return figure


def spread(quantity: QuantityCapability) -> go.Figure:
    """The values' histogram, the limits as lines, the marginal bands shaded; Cpk in the title."""
    title = f"{quantity.quantity} ({quantity.units or 'no limit'})"
    figure = go.Figure(layout=_layout(title, "calibrations", showlegend=False, bargap=0.05))
    figure.add_histogram(x=list(quantity.values), marker=dict(color="#0b4f9c"),
                         hovertemplate="%{x}: %{y}<extra></extra>")
    for bound, inward in ((quantity.low, 1), (quantity.high, -1)):
        if bound is None:
            continue
        figure.add_vline(x=bound, line=dict(color="#a1120b", width=3, dash="dash"))
        if quantity.band:
            figure.add_vrect(x0=bound, x1=bound + inward * quantity.band,
                             fillcolor=MARGINAL_BAND, line_width=0, layer="below")
    figure.update_layout(title=dict(text=f"n = {quantity.n} · Cpk {num(quantity.cpk, 2)}",
                                    x=0.01, y=0.98), margin=dict(t=50))
    return figure

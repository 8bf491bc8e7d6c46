"""Plotly figures for the pages, built on the server and drawn by the vendored plotly.js.

Each builder returns a `go.Figure`, except the live charts' (below), and `figure_json` makes
either safe to embed in a page. Colours match static/css/wimucal.css, and pass/marginal/fail
markers differ in shape as well as colour.
"""
from __future__ import annotations

import plotly.graph_objects as go
import plotly.io as pio
from markupsafe import Markup

from app.contracts.calibration import ChannelCalibration, StepResult
from app.pages.progress import step_durations_s

INK, SOFT, ACCENT = "#0b0f14", "#2e3a46", "#0b4f9c"
OUTCOME_STYLE = {  # outcome -> (colour, marker symbol)
    "pass": ("#0a6b2d", "circle"), "marginal": ("#b36b00", "diamond"),
    "fail": ("#a1120b", "x"), "none": (SOFT, "circle-open"),
}
FAIL_BAND, MARGINAL_BAND = "rgba(161,18,11,0.10)", "rgba(240,180,0,0.22)"


def _layout(x_title: str, y_title: str, **extra) -> dict:
    return dict(
        font=dict(family="DejaVu Sans, Arial, sans-serif", size=16, color=INK),
        margin=dict(l=80, r=20, t=20, b=60), paper_bgcolor="#ffffff", plot_bgcolor="#ffffff",
        xaxis=dict(title=dict(text=x_title), gridcolor="#d5dbe1", zerolinecolor="#8795a3",
                   linecolor=INK, ticks="outside"),
        yaxis=dict(title=dict(text=y_title), gridcolor="#d5dbe1", zerolinecolor="#8795a3",
                   linecolor=INK, ticks="outside"),
        legend=dict(orientation="h", y=1.02, yanchor="bottom", x=0),
        **extra)


def figure_json(figure: go.Figure | dict) -> Markup:
    """The figure (a go.Figure, or a plain figure dict) as JSON for a <script
    type="application/json"> block.

    '<', '>' and '&' are escaped so no value (a comment, a serial) can close the script.
    """
    text = pio.to_json(figure, validate=False)
    return Markup(text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026"))


def staircase_points(steps: list[dict], key: str) -> tuple[list[float], list[float]]:
    """(time s, value) corners of the nominal staircase of `key` (a rate or a stop angle)."""
    times_s, values, t_s = [0.0], [0.0], 0.0
    for step, duration_s in zip(steps, step_durations_s(steps), strict=True):
        t_s += duration_s - step["dwell_s"]
        times_s.append(t_s)
        values.append(step[key])
        t_s += step["dwell_s"]
        times_s.append(t_s)
        values.append(step[key])
    return times_s, values


def profile_staircase(steps: list[dict]) -> go.Figure:
    """The rate staircase; for the azimuth program (position moves) the angle it stops at."""
    moves = any(step.get("stop_angle_deg") is not None for step in steps)
    key, title = ("stop_angle_deg", "table angle (deg)") if moves else \
        ("commanded_rate_dps", "table rate (deg/s)")
    times_s, values = staircase_points(steps, key)
    figure = go.Figure(layout=_layout("time (s)", title, showlegend=False))
    figure.add_scatter(x=times_s, y=values, mode="lines", line=dict(color=ACCENT, width=3),
                       name=title)
    return figure


def _limit_shapes(figure: go.Figure, low: float | None, high: float | None,
                  band: float) -> None:
    """Shade the marginal band inside each bound and draw the bound itself."""
    for bound, inward in ((low, +1), (high, -1)):
        if bound is None:
            continue
        figure.add_hline(y=bound, line=dict(color="#a1120b", width=2, dash="dash"))
        if band:
            figure.add_hrect(y0=bound, y1=bound + inward * band, fillcolor=MARGINAL_BAND,
                             line_width=0, layer="below")


def trend(points: list[dict], y_title: str, limit) -> go.Figure:
    """One quantity of one channel across a unit's calibrations.

    `points`: {"at": datetime, "run": "run 12", "value", "stderr", "outcome", "label"}, oldest
    first; `limit`: an AcceptanceLimit or None. The x axis is the sequence of runs (the date
    is in the hover text): calibrations minutes or months apart read equally well.
    """
    figure = go.Figure(layout=_layout("run, oldest first", y_title, showlegend=False))
    figure.update_xaxes(type="category")
    if limit is not None:
        _limit_shapes(figure, limit.low, limit.high, limit.marginal_band)
    figure.add_scatter(
        x=[p["run"] for p in points], y=[p["value"] for p in points], mode="lines+markers",
        error_y=dict(type="data", array=[p["stderr"] or 0 for p in points], color=SOFT),
        line=dict(color=SOFT, width=1),
        marker=dict(size=14, color=[OUTCOME_STYLE[p["outcome"]][0] for p in points],
                    symbol=[OUTCOME_STYLE[p["outcome"]][1] for p in points],
                    line=dict(color=INK, width=1)),
        text=[f"{p['label']} · {p['at']:%Y-%m-%d %H:%M}" for p in points],
        hovertemplate="%{text}<br>%{y}<extra></extra>")
    return figure



# The live charts are built for every live-page load and every live stream event, so they are
# plain figure dicts: a go.Figure validates each value, 40 ms for a live page's two sample
# charts of 720 points, where the dicts take 4 ms. The JSON is a go.Figure's, template too.
_TEMPLATE = pio.templates[pio.templates.default].to_plotly_json()


def _plain_figure(layout: dict, traces: list[dict]) -> dict:
    return {"data": [{"type": "scatter", **trace} for trace in traces],
            "layout": {**layout, "template": _TEMPLATE}}


def live_rate(t_s: list[float], rate_dps: list[float]) -> dict:
    """The table rate the controller reported with each stored sample, against sample time:
    the staircase as it was run, on the sensor chart's time axis. The live stream extends it
    with each step; a page opened late draws the steps stored before it."""
    return _plain_figure(
        _layout("sample time (s)", "table rate (deg/s)", showlegend=False),
        [dict(x=t_s, y=rate_dps, mode="lines", name="reported by the controller",
              line=dict(color=ACCENT, width=3))])


TRACE_COLOURS = (ACCENT, "#8a3ffc", "#0a6b2d")


def live_sensor(channels: list[str], t_s: list[float], codes: dict[int, list[int]]) -> dict:
    """Raw codes of the watched channels, one trace each, as the steps arrive."""
    return _plain_figure(_layout("sample time (s)", "raw code (lsb)"), [
        dict(x=t_s, y=codes.get(i, []), mode="markers", name=name,
             marker=dict(size=4, color=TRACE_COLOURS[i % len(TRACE_COLOURS)]))
        for i, name in enumerate(channels)])


def step_means(points: list[tuple[int, float, float | None, float | None]],
               channel: str) -> dict:
    """(step index, commanded rate, mean, std) of each completed step: the response taking
    shape. Each marker is labelled with its step, so repeated rates (a zero at the start and
    the end) are told apart."""
    return _plain_figure(
        _layout("commanded table rate (deg/s)", f"{channel} step mean (lsb)", showlegend=False),
        [dict(x=[p[1] for p in points], y=[p[2] for p in points], mode="markers+text",
              text=[str(p[0]) for p in points], textposition="top right",
              textfont=dict(size=13, color=SOFT),
              error_y=dict(type="data", array=[p[3] or 0 for p in points], color=SOFT,
                           thickness=2),
              marker=dict(size=11, color=ACCENT, line=dict(color=INK, width=1)),
              name="step mean ± std")])


def _split_steps(record: ChannelCalibration) -> tuple[list[StepResult], list[StepResult]]:
    return [s for s in record.steps if s.used], [s for s in record.steps if not s.used]


def _stimulus_title(record: ChannelCalibration) -> str:
    unit = record.unit
    return {"rate": f"table rate (stimulus, {unit})",
            "centripetal": f"centripetal acceleration (stimulus, {unit})"}.get(
                record.stimulus, f"stimulus ({unit})")


def response_curve(record: ChannelCalibration) -> go.Figure:
    """Step means against stimulus, the fitted line over the linear range, excluded steps."""
    used, excluded = _split_steps(record)
    figure = go.Figure(layout=_layout(_stimulus_title(record), "step mean (lsb)"))
    low, high = record.range_min, record.range_max
    figure.add_vrect(x0=low, x1=high, fillcolor="rgba(11,79,156,0.08)", line_width=0,
                     layer="below", annotation_text="linear range",
                     annotation_position="top left")
    figure.add_scatter(x=[s.stimulus for s in used], y=[s.mean_lsb for s in used],
                       mode="markers", name="used in the fit",
                       error_y=dict(type="data", array=[s.std_lsb or 0 for s in used],
                                    color=SOFT),
                       marker=dict(size=10, color=ACCENT, line=dict(color=INK, width=1)))
    if excluded:
        figure.add_scatter(
            x=[s.stimulus for s in excluded], y=[s.mean_lsb for s in excluded],
            mode="markers", name="excluded",
            marker=dict(size=13, symbol="x", color="#a1120b"),
            text=[f"step {s.index}: {s.excluded_reason or 'excluded'}" for s in excluded],
            hovertemplate="%{text}<extra></extra>")
    offset, sensitivity = record.zero_offset_lsb, record.sensitivity
    figure.add_scatter(x=[low, high], y=[offset + sensitivity * low, offset + sensitivity * high],
                       mode="lines", name="weighted least-squares fit",
                       line=dict(color=INK, width=2))
    return figure


def residuals(record: ChannelCalibration) -> go.Figure:
    """Step mean minus the fitted line, for every step (excluded ones marked)."""
    used, excluded = _split_steps(record)
    figure = go.Figure(layout=_layout(_stimulus_title(record), "residual (lsb)"))
    figure.add_hline(y=0, line=dict(color=INK, width=1))
    figure.add_scatter(x=[s.stimulus for s in used], y=[s.residual_lsb for s in used],
                       mode="markers", name="used in the fit",
                       error_y=dict(type="data", array=[s.stderr_lsb or 0 for s in used],
                                    color=SOFT),
                       marker=dict(size=10, color=ACCENT, line=dict(color=INK, width=1)))
    if excluded:
        figure.add_scatter(x=[s.stimulus for s in excluded],
                           y=[s.residual_lsb for s in excluded], mode="markers",
                           name="excluded", marker=dict(size=13, symbol="x", color="#a1120b"))
    return figure

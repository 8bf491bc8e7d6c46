"""`wimucal analyze RUN_DIR`: calibrate a run directory offline and write the results beside it.

Reads the run directory (app.contracts.rundir), calls the engine (app.calibration), and writes into
RUN_DIR: calibration.json (machine-readable), report.md (for people) and response.html (the
interactive response curves, plotly.js embedded: lab networks are often closed). With --json
it prints the channel's JSON object (a list when no channel is named) on stdout.

Without --channel every channel the stimulus excites is calibrated (gyroscopes for a rate run,
accelerometers for a centripetal run); the others are listed in the report as not excited.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from app.calibration import ALGORITHM_VERSION, CalibrationError, calibrate_run
from app.calibration.engine import METHODS
from app.calibration.stimulus import STIMULUS_KIND, STIMULUS_UNIT
from app.contracts.calibration import ChannelCalibration
from app.contracts.rundir import RunData, RunDirError, read_run_dir


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="RUN_DIR", type=Path,
                        help="a run directory (run.json + step CSVs)")
    parser.add_argument("--channel", help="calibrate only this channel (e.g. gyro_z_440)")
    parser.add_argument("--method", choices=METHODS, default="robust",
                        help="linear-range rule: robust (default) or the paper's slope threshold")
    parser.add_argument("--threshold", type=float, default=None,
                        help="slope method: allowed relative change of the local slope "
                             "(default 0.05)")
    parser.add_argument("--radius-tolerance", type=float, default=None, metavar="METRES",
                        help="centripetal runs: radius uncertainty, for its share of the "
                             "sensitivity uncertainty (default: run.json radius_tolerance_m)")
    parser.add_argument("--json", action="store_true", help="print the calibration JSON on stdout")


def json_line(path: Path, key: str) -> str:
    """'path:line' of the first line naming `key` in a JSON file, so messages point at it."""
    try:
        for lineno, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            if f'"{key}"' in line:
                return f"{path}:{lineno}"
    except OSError:
        pass
    return str(path)


def calibration_document(run: RunData, results: list[dict[str, Any]],
                         method: str) -> dict[str, Any]:
    """calibration.json: the run's identity and each channel's record (to_dict())."""
    header = run.header
    return {
        "format": "wimucal-calibration/1",
        "algorithm_version": ALGORITHM_VERSION,
        "device_serial": header.get("device_serial"),
        "device_model": header.get("device_model"),
        "run_id": header.get("run_id"),
        "stimulus": header["stimulus"],
        "stimulus_unit": STIMULUS_UNIT[header["stimulus"]],
        "radius_m": header.get("radius_m"),
        "sample_rate_hz": header.get("sample_rate_hz"),
        "orientation": header.get("orientation"),
        "aligned_axis": header.get("aligned_axis"),
        "station": header.get("station"),
        "started_at": header.get("started_at"),
        "method": method,
        "model": {"direction": "raw -> physical",
                  "formula": "physical = (code - zero_offset_lsb) / sensitivity"},
        "channels": results,
    }


def _fmt(value: float | None, digits: int = 4) -> str:
    return "n/a" if value is None else f"{value:.{digits}g}"


def _channels(document: dict[str, Any]) -> list[ChannelCalibration]:
    return [ChannelCalibration.from_dict(c) for c in document["channels"]]


def report_markdown(document: dict[str, Any], skipped: list[str]) -> str:
    lines = [f"# Calibration of {document['device_serial']} ({document['stimulus']} run)", "",
             f"Method: {document['method']}; algorithm {document['algorithm_version']}; "
             f"model {document['model']['formula']} (raw -> {document['stimulus_unit']}).", ""]
    lines += ["| channel | role | zero offset [lsb] | sensitivity [lsb/unit] | range | "
              "nonlinearity max/rms [%FS] | asymmetry [%] | chi2/dof | steps used | excluded |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    channels = _channels(document)
    for c in channels:
        lines.append(
            f"| {c.channel} | {c.role} "
            f"| {c.zero_offset_lsb:.3f} ± {c.zero_offset_stderr:.2g} "
            f"| {c.sensitivity:.5g} ± {c.sensitivity_stderr:.2g} "
            f"| {c.range_min:g} .. {c.range_max:g} {c.unit} "
            f"| {_fmt(c.nonlinearity_pct_fs, 3)} / {_fmt(c.nonlinearity_rms_pct_fs, 3)} "
            f"| {_fmt(c.asymmetry_pct, 3)} | {c.chi2:.1f}/{c.dof} | {c.n_steps_used} "
            f"| {len(c.steps_excluded)} |")
    lines.append("")
    for c in channels:
        extras = []
        if c.bias is not None:
            extras.append(f"bias vs datasheet zero {c.bias.value:.3g} ± "
                          f"{c.bias.stderr:.2g} {c.bias.unit}")
        if c.cross_axis_pct is not None:
            extras.append(f"cross-axis {_fmt(c.cross_axis_pct.value, 3)} ± "
                          f"{_fmt(c.cross_axis_pct.stderr, 2)} % of "
                          f"{c.cross_axis_pct.reference_channel}")
        if c.gain_ratio_440_2000 is not None:
            extras.append(f"gain ratio 440/2000 {_fmt(c.gain_ratio_440_2000.value, 5)} ± "
                          f"{_fmt(c.gain_ratio_440_2000.stderr, 2)}")
        if c.noise is not None:
            n = c.noise
            extras.append(f"random walk {n.random_walk:.3g} {n.random_walk_unit} "
                          f"(tau 1 s), bias instability {n.bias_instability:.3g} "
                          f"{n.bias_instability_unit} at tau {n.bias_instability_tau_s:.3g} s"
                          + (" (upper bound: dwell too short)"
                             if n.bias_instability_bounded_by_dwell else ""))
        if c.radius is not None:
            extras.append(f"radius tolerance share of sensitivity variance "
                          f"{100 * c.radius.radius_share_of_variance:.1f} %")
        excluded = ", ".join(f"{e.index} ({e.reason})" for e in c.steps_excluded)
        if excluded:
            extras.append(f"excluded steps: {excluded}")
        lines += [f"## {c.channel}", ""] + [f"- {e}" for e in extras] + [""]
    if skipped:
        lines += [f"Not calibrated (not excited by a {document['stimulus']} run): "
                  f"{', '.join(skipped)}.", ""]
    return "\n".join(lines)


def response_html(document: dict[str, Any]) -> str:
    """One figure per channel: step means with the fit and linear range, and the residuals."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    parts = []
    for number, c in enumerate(_channels(document)):
        fig = make_subplots(rows=2, cols=1, shared_xaxes=True, row_heights=[0.7, 0.3],
                            vertical_spacing=0.06,
                            subplot_titles=(f"{c.channel}: response", "residual from the fit"))
        for used, name, symbol in ((True, "used", "circle"), (False, "excluded", "x")):
            group = [s for s in c.steps if s.used == used]
            if not group:
                continue
            text = [f"step {s.index}: n={s.n}, glitches={s.glitches}"
                    + (f", {s.excluded_reason}" if s.excluded_reason else "") for s in group]
            x = [s.stimulus for s in group]
            fig.add_trace(go.Scatter(x=x, y=[s.mean_lsb for s in group], mode="markers",
                                     name=f"{name} steps", marker={"symbol": symbol},
                                     error_y={"type": "data",
                                              "array": [s.stderr_lsb for s in group]},
                                     text=text), row=1, col=1)
            fig.add_trace(go.Scatter(x=x, y=[s.residual_lsb for s in group], mode="markers",
                                     name=f"{name} residual", marker={"symbol": symbol},
                                     showlegend=False, text=text), row=2, col=1)
        xs = np.array([s.stimulus for s in c.steps])
        line_x = np.array([xs.min(), xs.max()])
        fig.add_trace(go.Scatter(x=line_x, y=c.zero_offset_lsb + c.sensitivity * line_x,
                                 mode="lines", name="WLS fit"), row=1, col=1)
        for row in (1, 2):
            fig.add_vrect(x0=c.range_min, x1=c.range_max, fillcolor="green", opacity=0.08,
                          line_width=0, row=row, col=1)
        fig.update_xaxes(title_text=f"stimulus [{document['stimulus_unit']}] "
                                    "(shaded: linear range)", row=2, col=1)
        fig.update_yaxes(title_text="code [lsb]", row=1, col=1)
        fig.update_yaxes(title_text="lsb", row=2, col=1)
        fig.update_layout(height=650, title=f"{document['device_serial']} {c.channel}: "
                          f"{c.zero_offset_lsb:.2f} lsb + {c.sensitivity:.5g} lsb/unit * x")
        parts.append(fig.to_html(full_html=False, include_plotlyjs=(number == 0)))
    return ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>wimucal response "
            f"{document['device_serial']}</title></head><body>\n" + "\n".join(parts)
            + "\n</body></html>\n")


def run(args: argparse.Namespace) -> int:
    header_path = args.run_dir / "run.json"
    try:
        data = read_run_dir(args.run_dir)
        stimulus = data.header["stimulus"]
        if stimulus not in STIMULUS_KIND:
            raise CalibrationError(f"{json_line(header_path, 'stimulus')}: stimulus {stimulus!r} "
                                   "is a validation run; analyze calibrates 'rate' and "
                                   "'centripetal' runs")
        if args.channel is not None and args.channel not in {c.name for c in data.channels}:
            known = ", ".join(c.name for c in data.channels)
            raise CalibrationError(f"{json_line(header_path, 'channels')}: no channel "
                                   f"{args.channel!r}; the run has: {known}")
        if not data.steps:
            raise CalibrationError(f"{json_line(header_path, 'steps')}: the run has no steps")
        calibrations = calibrate_run(data, method=args.method, threshold=args.threshold,
                                     channels=[args.channel] if args.channel else None,
                                     radius_tolerance_m=args.radius_tolerance)
    except (RunDirError, CalibrationError) as exc:
        message = str(exc)
        if "too few usable steps" in message:
            message = message.replace(str(header_path), json_line(header_path, "steps"), 1)
        print(f"wimucal analyze: {message}", file=sys.stderr)
        return 2
    results = [c.to_dict() for c in calibrations]
    kind = STIMULUS_KIND[stimulus]
    skipped = [c.name for c in data.channels if c.kind != kind]
    document = calibration_document(data, results, args.method)
    (args.run_dir / "calibration.json").write_text(json.dumps(document, indent=2) + "\n",
                                                   encoding="utf-8")
    (args.run_dir / "report.md").write_text(report_markdown(document, skipped), encoding="utf-8")
    (args.run_dir / "response.html").write_text(response_html(document), encoding="utf-8")
    if args.json:
        print(json.dumps(results[0] if args.channel else results, indent=2))
    else:
        for c in calibrations:
            print(f"{c.channel:12s} "
                  f"offset {c.zero_offset_lsb:9.3f} ± {c.zero_offset_stderr:.2g} lsb"
                  f"  sensitivity {c.sensitivity:9.5f} ± {c.sensitivity_stderr:.2g}"
                  f"  range {c.range_min:g}..{c.range_max:g} {c.unit}")
        print(f"wrote {args.run_dir / 'calibration.json'}, report.md, response.html")
    return 0

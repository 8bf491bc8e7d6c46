"""fit_unit: one model per unit, from the runs of its calibration plan.

    fit_unit(runs, records, plan) -> UnitCalibration

`runs` are the unit's completed runs (RunData); `records` the per-channel calibrations of each
run by run id (the engine's calibrate_run output: the linear ranges and the per-channel
figures that stay per channel). Refused, with the reason, never a partial model:
- runs of different units (serial, device model or the unit id in its packets): UnitFitError;
- a device model with no plan, or a plan item no run satisfies: IncompleteUnit, whose
  `missing` lists the items ("incomplete: needs +y up on the 2000 range").
Runs that satisfy no plan item (a validation run, an extra profile) are left out.
Two runs that disagree beyond their uncertainty do not stop the fit: they are `flags` on the
record for QA (flags.py).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from datetime import UTC, datetime

import numpy as np

from app.contracts.calibration import ChannelCalibration
from app.contracts.plan import CalibrationPlan, PlanItem, plan_for
from app.contracts.rundir import RunData
from app.contracts.unit_calibration import (
    ChannelLimits,
    RunRef,
    Temperature,
    Triad,
    UnitCalibration,
)

from ..datasheet import TEMP_LSB_PER_DEGC, TEMP_ZERO_DEGC_LSB
from .flags import PairZ, flags_from, pair_statistics, run_level
from .magnetometer import MagRun, fit_magnetometer
from .steps import RunSteps, run_steps, started_at_s
from .triads import AXES, _selection, fit_output, triad_record

TRIADS = (("gyro_440", "deg/s", ("gyro_x_440", "gyro_y_440", "gyro_z_440")),
          ("gyro_2000", "deg/s", ("gyro_x_2000", "gyro_y_2000", "gyro_z_2000")),
          ("acc", "g", ("acc_x", "acc_y", "acc_z")))
MAG_CHANNELS = ("mag_x", "mag_y", "mag_z")


class UnitFitError(ValueError):
    """The runs cannot make one unit's model; the message says why."""


class IncompleteUnit(UnitFitError):
    def __init__(self, missing: Sequence[PlanItem]) -> None:
        self.missing = tuple(missing)
        super().__init__("incomplete: needs " + "; ".join(item.need for item in self.missing))


def unit_identity(runs: Sequence[RunData]) -> tuple[str, str, int | None]:
    """(serial, device model, unit id) shared by every run, else UnitFitError naming two."""
    if not runs:
        raise UnitFitError("no runs: a unit calibration needs the runs of its plan")
    first = runs[0]
    ident = {"serial": str(first.header["device_serial"]).strip().upper(),
             "device model": first.header.get("device_model"),
             "unit id": first.header.get("unit_id")}
    for run in runs[1:]:
        other = {"serial": str(run.header["device_serial"]).strip().upper(),
                 "device model": run.header.get("device_model"),
                 "unit id": run.header.get("unit_id")}
        for key, value in other.items():
            if key == "unit id" and (value is None or ident[key] is None):
                ident[key] = ident[key] if ident[key] is not None else value
                continue
            if value != ident[key]:
                raise UnitFitError(
                    f"runs of different units: run {_run_id(first)} has {key} "
                    f"{ident[key]!r}, run {_run_id(run)} has {value!r}")
    unit_id = ident["unit id"]
    return str(ident["serial"]), str(ident["device model"]), \
        int(unit_id) if unit_id is not None else None


def _run_id(run: RunData) -> str:
    return str(run.header.get("run_id") or run.path.name)


def plan_coverage(plan: CalibrationPlan, runs: Sequence[RunData]) -> dict[str, list[str]]:
    """Per plan item, the ids of the runs that satisfy it (runs in the order given)."""
    return {key: list(ids) for key, ids in plan.coverage(
        [(_run_id(r), str(r.header["stimulus"]), str(r.header.get("profile")),
          str(r.header.get("orientation") or "+z")) for r in runs]).items()}


def _limits(name: str, unit: str, records: Mapping[str, Sequence[ChannelCalibration]],
            run_ids: Sequence[str]) -> ChannelLimits:
    """The narrowest range and the worst nonlinearity of the channel's aligned records."""
    aligned = [(rid, r) for rid in run_ids for r in records.get(rid, ())
               if r.channel == name and r.role == "aligned"]
    if not aligned:
        return ChannelLimits(name, unit, None, None, None, None, None)
    nonlinear = [r.nonlinearity_pct_fs for _, r in aligned if r.nonlinearity_pct_fs is not None]
    asymmetric = [r.asymmetry_pct for _, r in aligned if r.asymmetry_pct is not None]
    return ChannelLimits(name, unit, max(r.range_min for _, r in aligned),
                         min(r.range_max for _, r in aligned),
                         max(nonlinear) if nonlinear else None,
                         max(asymmetric, key=abs) if asymmetric else None,
                         ",".join(rid for rid, _ in aligned))


def fit_triads(steps: Sequence[RunSteps], channel_names: Sequence[str],
               records: Mapping[str, Sequence[ChannelCalibration]], t_ref_s: float
               ) -> tuple[list[Triad], list[PairZ]]:
    triads, pairs = [], []
    for sensor, unit, channels in TRIADS:
        outputs = []
        for axis, name in enumerate(channels):
            column = list(channel_names).index(name)
            outputs.append(fit_output(steps, sensor, name, column, axis, records, t_ref_s))
        triad = triad_record(sensor, channels, unit, outputs)
        triads.append(triad)
        for out, name in zip(outputs, channels, strict=True):
            levels = []
            for run in steps:
                if run.stimulus not in ("rate", "static"):
                    continue
                keep = _selection(run, sensor, name, out.column, out.axis, records)
                level = run_level(run, name, out.column, out.axis, out.fit.q_lsb_per_rts, keep)
                if level is not None:
                    levels.append(level)
            pairs += pair_statistics(levels, triad, out.axis, out.fit.q_lsb_per_rts)
    return triads, pairs


def fit_unit(runs: Sequence[RunData], records: Mapping[str, Sequence[ChannelCalibration]],
             plan: CalibrationPlan | None = None) -> UnitCalibration:
    """The unit's model (fit_unit_with_pairs also returns every pair statistic)."""
    return fit_unit_with_pairs(runs, records, plan)[0]


def fit_unit_with_pairs(runs: Sequence[RunData],
                        records: Mapping[str, Sequence[ChannelCalibration]],
                        plan: CalibrationPlan | None = None
                        ) -> tuple[UnitCalibration, list[PairZ]]:
    serial, model, unit_id = unit_identity(runs)
    try:
        plan = plan or plan_for(model)
    except ValueError as exc:
        raise UnitFitError(str(exc)) from None
    if plan.device_model != model:
        raise UnitFitError(f"plan {plan.name!r} is for {plan.device_model!r}; the runs are of "
                           f"a {model!r}")
    coverage = plan_coverage(plan, runs)
    missing = [item for item in plan.items if not coverage[item.key]]
    if missing:
        raise IncompleteUnit(missing)
    used_ids = {rid for ids in coverage.values() for rid in ids}
    used = sorted((r for r in runs if _run_id(r) in used_ids), key=started_at_s)
    origin_s = started_at_s(used[0])
    steps = [run_steps(r, origin_s) for r in used]
    channel_names = [c.name for c in used[0].channels]
    end_s = max(float(s.t_s[-1] + s.dur_s[-1] / 2) for s in steps if s.t_s.size)
    try:
        triads, pairs = fit_triads(steps, channel_names, records, end_s)
        mag_columns = [channel_names.index(n) for n in MAG_CHANNELS]
        mag_runs = [MagRun(np.array(s.mount.table_to_unit()[:, 2]),
                           np.concatenate([st.codes[:, mag_columns] for st in r.steps
                                           if st.codes.size]))
                    for r, s in zip(used, steps, strict=True) if s.stimulus == "rate"]
        magnetometer = fit_magnetometer(MAG_CHANNELS, mag_runs, plan.local_field_gauss)
    except ValueError as exc:
        raise UnitFitError(f"unit {serial}: {exc}") from None
    run_ids = [_run_id(r) for r in used]
    limits = tuple(_limits(name, unit, records, run_ids)
                   for _, unit, names in TRIADS for name in names)
    refs = tuple(RunRef(run_id=_run_id(r), profile=str(r.header.get("profile")),
                        stimulus=str(r.header["stimulus"]),
                        orientation=str(r.header.get("orientation")),
                        started_at=str(r.header.get("started_at")),
                        plan_items=tuple(k for k, ids in coverage.items() if _run_id(r) in ids))
                 for r in used)
    record = UnitCalibration(
        device_serial=serial, device_model=model, unit_id=unit_id, plan=plan.name, runs=refs,
        reference_time=datetime.fromtimestamp(origin_s + end_s, UTC).isoformat(),
        gyro=tuple(triads[:2]), accelerometer=triads[2], magnetometer=magnetometer,
        temperature=Temperature("temp", TEMP_ZERO_DEGC_LSB, TEMP_LSB_PER_DEGC),
        channels=limits, flags=flags_from(pairs),
        table_time_s=float(sum(s.t_s[-1] + s.dur_s[-1] / 2 - s.t_s[0] + s.dur_s[0] / 2
                               for s in steps if s.t_s.size)))
    return record, pairs


__all__ = ["AXES", "IncompleteUnit", "UnitFitError", "fit_unit", "fit_unit_with_pairs",
           "plan_coverage", "unit_identity"]

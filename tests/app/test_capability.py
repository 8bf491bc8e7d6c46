"""Yield and Cpk against an independent computation on 1,000 generated calibrations: the
population (newest version, completed calibrating runs, in the period, per device model),
the counts, mean, sample deviation, Cp and Cpk, to 1e-9; the CSV, the API and the QA page."""
from __future__ import annotations

import csv
import io
import math
import statistics
from datetime import UTC, date, datetime, timedelta

import numpy as np
import pytest

from app.models import Calibration, Device, Run
from app.services import capability, profiles, stations

START, END = date(2026, 3, 1), date(2026, 6, 1)
N = 1000
# The seeded limits of the 4.5X output (migration 0002), written out again here:
# (low, high, marginal band) per quantity.
SEED_LIMITS = {"sensitivity": (3.347, 4.091, 0.1), "zero_offset_lsb": (2000.0, 2425.0, 50.0),
               "nonlinearity_pct_fs": (None, 1.0, 0.2)}


def _outcome(value: float, low: float | None, high: float | None, band: float) -> str:
    if (low is not None and value < low) or (high is not None and value > high):
        return "fail"
    if (low is not None and value < low + band) or (high is not None and value > high - band):
        return "marginal"
    return "pass"


@pytest.fixture
def generated(session_factory):
    """N calibrations of gyro_z_440 in the period on WIMU-T1 and WIMU-T2 units, plus what
    must stay out: older versions, runs outside the period, verification, aborted runs,
    cross-axis channels. Returns the values that count, per model and quantity."""
    rng = np.random.default_rng(14)
    counted: dict[str, dict[str, list[float]]] = {}
    with session_factory() as session:
        profiles.sync_profiles(session)
        station, _ = stations.create_station(session, "cap-1")
        devices = [Device(serial=f"CAP-{i:04d}", model="WIMU-T1" if i % 3 else "WIMU-T2")
                   for i in range(N)]
        session.add_all(devices)
        session.flush()
        span_s = (END - START).days * 86400

        def run(device, kind="calibration", status="completed", at=None):
            created = at or datetime.combine(START, datetime.min.time(), tzinfo=UTC) + \
                timedelta(seconds=float(rng.uniform(0, span_s - 1)))
            row = Run(device=device, station=station, profile_name="quick",
                      profile_snapshot={}, orientation="+z", kind=kind, status=status,
                      created_at=created)
            session.add(row)
            return row

        def calibration(run_row, version, values, role="aligned", channel="gyro_z_440"):
            session.add(Calibration(
                run=run_row, channel=channel, version=version, method="robust",
                algorithm_version="test", unit="deg/s", role=role, result={},
                created_by="test", sensitivity=values[0], zero_offset_lsb=values[1],
                nonlinearity_pct_fs=values[2], limits_version=1))

        for device in devices:
            values = (float(rng.normal(3.72, 0.12)), float(rng.normal(2211.0, 80.0)),
                      float(abs(rng.normal(0.5, 0.3))))
            run_row = run(device, kind="rerun" if rng.uniform() < 0.2 else "calibration")
            calibration(run_row, 1, (5.0, 0.0, 9.0))          # superseded by version 2
            calibration(run_row, 2, values)
            calibration(run_row, 1, (0.01, 2200.0, None), role="cross-axis",
                        channel="gyro_x_440")
            for quantity, value in zip(SEED_LIMITS, values, strict=True):
                counted.setdefault(device.model, {}).setdefault(quantity, []).append(value)
        for device in devices[:30]:
            calibration(run(device, kind="verification"), 1, (9.0, 9.0, 9.0))
            calibration(run(device, status="aborted"), 1, (9.0, 9.0, 9.0))
            outside = datetime.combine(END, datetime.min.time(), tzinfo=UTC)
            calibration(run(device, at=outside), 1, (9.0, 9.0, 9.0))
        session.commit()
    return counted


def test_yield_and_cpk_agree_with_an_independent_computation(session, generated):
    result = capability.capability(session, START, END)
    assert result.limits_version == 1
    assert {q.channel for q in result.quantities} == {"gyro_z_440"}  # no cross-axis channel
    figures = {(q.device_model, q.quantity): q for q in result.quantities
               if q.channel == "gyro_z_440"}
    assert sum(len(v["sensitivity"]) for v in generated.values()) == N
    for model, by_quantity in generated.items():
        for quantity, values in by_quantity.items():
            low, high, band = SEED_LIMITS[quantity]
            got = figures[(model, quantity)]
            mean, sd = statistics.fmean(values), statistics.stdev(values)
            outcomes = [_outcome(v, low, high, band) for v in values]
            sides = [s for s in ((high - mean) if high is not None else None,
                                 (mean - low) if low is not None else None) if s is not None]
            assert got.n == len(values)
            assert math.isclose(got.mean, mean, rel_tol=0, abs_tol=1e-9 * abs(mean))
            assert math.isclose(got.std, sd, rel_tol=1e-9)
            assert math.isclose(got.cpk, min(sides) / (3 * sd), rel_tol=0, abs_tol=1e-9)
            if low is not None:
                assert math.isclose(got.cp, (high - low) / (6 * sd), rel_tol=0, abs_tol=1e-9)
            else:
                assert got.cp is None
            for outcome in ("pass", "marginal", "fail"):
                assert got.count(outcome) == outcomes.count(outcome)
            assert math.isclose(got.yield_fraction, sum(o != "fail" for o in outcomes)
                                / len(values), rel_tol=0, abs_tol=1e-12)
    channel = {c.device_model: c for c in result.channels if c.channel == "gyro_z_440"}
    for model, by_quantity in generated.items():
        rows = list(zip(*(by_quantity[q] for q in SEED_LIMITS), strict=True))
        bad = sum(any(_outcome(v, *SEED_LIMITS[q]) == "fail"
                      for q, v in zip(SEED_LIMITS, row, strict=True)) for row in rows)
        assert (channel[model].n, channel[model].failed) == (len(rows), bad)
        assert 0 < bad < len(rows)  # the generated spread exercises both


def test_one_model_and_an_empty_period(session, generated):
    only = capability.capability(session, START, END, model="WIMU-T2")
    assert {q.device_model for q in only.quantities} == {"WIMU-T2"}
    empty = capability.capability(session, date(2020, 1, 1), date(2020, 2, 1))
    assert empty.quantities == [] and empty.channels == []


def test_the_csv_the_api_and_the_page(client_as, session_factory, generated):
    client = client_as("qa")
    params = {"start": START.isoformat(), "end": END.isoformat(), "model": "WIMU-T1"}
    rows = list(csv.DictReader(io.StringIO(client.get("/quality.csv", params=params).text)))
    with session_factory() as session:
        expected = capability.capability(session, START, END, model="WIMU-T1")
    row = next(r for r in rows if r["channel"] == "gyro_z_440" and r["quantity"] == "sensitivity")
    figure = next(q for q in expected.quantities
                  if q.channel == "gyro_z_440" and q.quantity == "sensitivity")
    assert float(row["cpk"]) == figure.cpk and int(row["n"]) == figure.n
    assert row["limits_version"] == "1" and row["low"] == "3.347"
    api = client.get("/api/v1/quality/capability", params=params).json()
    assert {(r["channel"], r["quantity"], r["cpk"]) for r in api} == \
        {(r["channel"], r["quantity"], float(r["cpk"]) if r["cpk"] else None) for r in rows}
    page = client.get("/quality", params={**params, "channel": "gyro_z_440"}).text
    assert 'id="yield-chart"' in page and 'id="spread-sensitivity"' in page
    assert client.get("/quality", params={"start": "2026-06-01",
                                          "end": "2026-01-01"}).status_code == 422

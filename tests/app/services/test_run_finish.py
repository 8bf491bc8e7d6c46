"""A run's end as the station reports it: the analysis reads and computes before the
transaction writes anything, so it never holds SQLite's write lock (which every station's step
commits wait for) while the engine works."""
from __future__ import annotations

from sqlalchemy import event, func, select

from app.contracts.protocol import RunFinished, RunStarted
from app.models import Calibration
from app.services import ingest, profiles, runs, stations
from tests.fixtures.run_data import QUICK_RATES_DPS, quick_header, quick_step

WRITES = ("INSERT", "UPDATE", "DELETE")


def test_the_analysis_reads_before_the_first_write_and_its_results_are_stored(engine,
                                                                              session_factory):
    with session_factory() as session:
        profiles.sync_profiles(session)
        stations.create_station(session, "lab-1")
        run_id = runs.create_run(session, station_name="lab-1", device_serial="WIMU-0001",
                                 profile_name="quick", orientation="+z", radius_m=None,
                                 operator="t").id
        session.commit()
    ingest.store(session_factory, "lab-1", RunStarted(run_id=run_id,
                                                      header=quick_header("WIMU-0001")))
    with session_factory() as session:
        for index in range(len(QUICK_RATES_DPS)):
            runs.store_step(session, run_id, **quick_step(index))
        session.commit()

    statements: list[str] = []

    def record(conn, cursor, statement, parameters, context, executemany):
        statements.append(" ".join(statement.split()).upper())

    event.listen(engine, "before_cursor_execute", record)
    try:
        ingest.store(session_factory, "lab-1", RunFinished(
            run_id=run_id, outcome="completed", reason="", steps_total=len(QUICK_RATES_DPS)))
    finally:
        event.remove(engine, "before_cursor_execute", record)

    samples_read = max(i for i, s in enumerate(statements) if "STEP_SAMPLES" in s)
    first_write = min(i for i, s in enumerate(statements) if s.startswith(WRITES))
    assert samples_read < first_write, statements
    with session_factory() as session:
        run = runs.get_run(session, run_id)
        assert (run.status, run.reason) == ("completed", None)
        assert session.scalar(select(func.count()).select_from(Calibration)
                              .where(Calibration.run_id == run_id)) > 0

"""GET /metrics: admins or the scraper's token only; counts what a station's link did."""
from __future__ import annotations

import re

from app.contracts.protocol import (
    PROTOCOL_VERSION,
    Hello,
    RunFinished,
    RunStarted,
    Samples,
    StepMessage,
    parse_server_message,
)
from app.services import profiles, runs, stations
from tests.fixtures.run_data import quick_header, quick_step


def _value(exposition: str, sample: str) -> float:
    match = re.search(rf"^{re.escape(sample)} (\S+)$", exposition, re.MULTILINE)
    assert match, f"{sample} not in the exposition"
    return float(match[1])


def _one_run(client, session_factory) -> None:
    """A station connects, stores two steps (one of them twice) and finishes its run."""
    with session_factory() as session:
        profiles.sync_profiles(session)
        _, token = stations.create_station(session, "lab-1")
        run_id = runs.create_run(session, station_name="lab-1", device_serial="WIMU-0001",
                                 profile_name="quick", orientation="+z", radius_m=None,
                                 operator="t").id
        session.commit()
    steps = [quick_step(i) for i in (0, 1, 1)]
    with client.websocket_connect("/agent/ws") as ws:
        ws.send_text(Hello(protocol_version=PROTOCOL_VERSION, token=token).to_json())
        assert parse_server_message(ws.receive_text()).type == "welcome"
        ws.send_text(RunStarted(run_id=run_id, header=quick_header("WIMU-0001")).to_json())
        for index, step in zip((0, 1, 1), steps, strict=True):
            ws.send_text(StepMessage(run_id=run_id, index=index,
                                     commanded_rate_dps=step["commanded_rate_dps"],
                                     samples=Samples.from_arrays(step["t_s"],
                                                                 step["table_rate_dps"],
                                                                 step["codes"])).to_json())
        ws.send_text(RunFinished(run_id=run_id, outcome="aborted", reason="operator",
                                 steps_total=2).to_json())
        for _ in range(5):
            assert parse_server_message(ws.receive_text()).type == "ack"


def test_admins_read_the_counts_of_what_a_station_did(client, client_as, session_factory):
    _one_run(client, session_factory)
    response = client_as("admin").get("/metrics")
    assert response.status_code == 200 and response.headers["content-type"].startswith(
        "text/plain")
    text = response.text
    assert _value(text, "wimucal_steps_ingested_total") == 2          # the resend not counted
    assert _value(text, "wimucal_step_ack_seconds_count") == 3        # every step acked
    assert _value(text, 'wimucal_runs_finished_total{outcome="aborted"}') == 1
    assert _value(text, "wimucal_stations_connected") == 0            # it has gone
    assert _value(text, "wimucal_live_subscribers") == 0


def test_others_are_refused_and_the_scraper_token_is_let_in(app, client, client_as):
    assert client.get("/metrics").status_code == 401
    assert client_as("operator").get("/metrics").status_code == 403
    app.state.settings = app.state.settings.model_copy(update={"metrics_token": "scrape-me"})
    assert client.get("/metrics", headers={"Authorization": "Bearer wrong"}).status_code == 401
    scraped = client.get("/metrics", headers={"Authorization": "Bearer scrape-me"})
    assert scraped.status_code == 200 and "wimucal_steps_ingested_total" in scraped.text

"""The live page keeps up through a reload and a server restart (SIGKILL), without the
operator reloading after the restart, and its abort button stops the run.

The abort must reach a run still turning, however slow a loaded machine makes the restart
(half a minute at a load average of 12 on two cores): the paper's full gyro test (52 steps)
in real time lasts about 200 s, several times what the test takes to reach its abort."""
from __future__ import annotations

import pytest
from playwright.sync_api import Page, expect

from tests.pages.conftest import OPERATOR, STATION, log_in, screenshot
from tests.processes import wait_until

STEP_ROWS = "#live-steps tr[data-step-index]"
LONG_PROFILE = "gyrtst2p"


@pytest.fixture
def sim_time_scale() -> float:
    return 1.0


def test_reload_restart_and_abort(page: Page, server, station):
    run = server.api().post("/api/v1/runs", json={
        "station": STATION, "device_serial": "WIMU-0100", "profile": LONG_PROFILE,
        "orientation": "+z"}).json()
    log_in(page, server, OPERATOR, next_path=f"/runs/{run['id']}/live")
    wait_until(lambda: page.locator(STEP_ROWS).count() >= 2, 120, "two steps on the live page")

    dashboard = page.context.new_page()
    dashboard.goto(server.url + "/")
    card = dashboard.get_by_test_id(f"run-in-progress-{run['id']}")
    expect(card.locator("progress")).to_be_visible()
    expect(dashboard.get_by_test_id(f"station-{STATION}").get_by_test_id("light-motion")) \
        .to_have_attribute("data-state", "on")
    screenshot(dashboard, "08-dashboard-run-in-progress")
    dashboard.close()

    page.reload()
    expect(page.locator(STEP_ROWS).first).to_be_visible()
    before_restart = page.locator(STEP_ROWS).count()
    assert before_restart >= 2

    server.stop()
    server.start()
    page.evaluate("window.__not_reloaded = true")
    # The agent reconnects and resends; the page's event stream reconnects by itself.
    wait_until(lambda: page.locator(STEP_ROWS).count() > before_restart + 1, 150,
               "new steps pushed to the live page after the server restart")
    expect(page.get_by_test_id("light-connection")).to_have_text("connected")
    assert page.evaluate("window.__not_reloaded") is True
    screenshot(page, "09-live-after-restart")

    assert server.api().get(f"/api/v1/runs/{run['id']}").json()["status"] == "running", \
        "the run ended before the test could abort it: the machine is slower than this test allows"
    page.once("dialog", lambda dialog: dialog.accept())
    page.get_by_test_id("abort").click()
    # The run's final event (which the abort brings at once) replaces the button, not this.
    expect(page.get_by_test_id("abort-result")).to_contain_text("Abort sent")
    expect(page.get_by_test_id("run-final")).to_have_attribute("data-outcome", "aborted",
                                                               timeout=30_000)
    expect(page.get_by_test_id("abort-card-finished")).to_be_visible()
    expect(page.get_by_test_id("abort-result")).to_contain_text("Abort sent")
    assert server.api().get(f"/api/v1/runs/{run['id']}").json()["status"] \
        == "aborted"
    screenshot(page, "10-live-aborted")

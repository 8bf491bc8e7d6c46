"""The lab's day in the browser: start a run from the form, watch it live to the end without
reloading, open the results, approve as QA, and find the value in the production export."""
from __future__ import annotations

from playwright.sync_api import Page, expect

from tests.pages.conftest import STATION, screenshot

SERIAL = "WIMU-0042"


def test_start_watch_review_approve_export(page: Page, server, station):
    errors = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.goto(server.url + "/")
    expect(page.get_by_test_id(f"station-{STATION}").get_by_test_id("light-connection")) \
        .to_have_text("connected")
    screenshot(page, "01-dashboard")

    page.goto(server.url + "/runs/new")
    page.select_option("#station", STATION)
    page.fill("#device_serial", SERIAL.lower())  # a scanner types, then Enter
    page.press("#device_serial", "Enter")
    expect(page.locator("#serial-feedback")).to_contain_text("New unit")
    expect(page.locator("#profile")).to_be_focused()
    page.select_option("#profile", "quick")
    expect(page.locator("#profile")).to_have_value("quick")  # the form re-rendered by htmx
    page.fill("#orientation", "+z")
    page.fill("#operator", "Ann Operator")
    screenshot(page, "02-start-form")
    page.get_by_test_id("start").click()

    page.wait_for_url("**/runs/*/live")
    run_id = int(page.url.rstrip("/").split("/")[-2])
    expect(page.get_by_test_id("light-connection")).to_have_text("connected")
    # Steps appear as they complete, pushed by the server: the page is never reloaded.
    page.evaluate("window.__loaded_once = true")
    expect(page.locator("#live-steps tr[data-step-index]").first).to_be_visible(timeout=60_000)
    screenshot(page, "03-live-run")
    expect(page.get_by_test_id("run-final")).to_be_visible(timeout=120_000)
    assert page.evaluate("window.__loaded_once") is True, "the live page was reloaded"
    expect(page.get_by_test_id("run-final")).to_have_attribute("data-outcome", "completed")
    assert page.locator("#live-steps tr[data-step-index]").count() == 8  # quick: 8 steps
    # Every step's samples reached the sensor chart: 2 channels, points from all 8 steps.
    sensor_points = page.evaluate(
        "document.getElementById('live-sensor').data.map(trace => trace.x.length)")
    assert len(sensor_points) == 2 and min(sensor_points) >= 8 * 50
    screenshot(page, "04-live-run-complete")

    page.get_by_test_id("open-results").click()
    page.wait_for_url(f"**/runs/{run_id}")
    expect(page.get_by_test_id("selected-channel")).to_have_text("gyro_z_440")
    expect(page.locator("#calibration-values")).to_contain_text("2211.84 lsb")  # datasheet
    expect(page.locator("#response-curve .main-svg").first).to_be_visible()
    screenshot(page, "05-run-detail")

    calibration_id = int(page.locator("form.review-form").get_attribute("id").split("-")[1])
    page.fill(f"#reviewer-{calibration_id}", "Quinn QA")
    page.fill(f"#comment-{calibration_id}", "Within limits; fit looks clean.")
    page.locator(f"#review-{calibration_id} button[value=approved]").click()
    expect(page.locator("#run-calibration")).to_contain_text("approved by Quinn QA")
    screenshot(page, "06-run-approved")

    page.goto(server.url + f"/devices/{SERIAL}")
    expect(page.locator("#current-values")).to_contain_text("gyro_z_440")
    expect(page.locator("#trend-zero_offset_lsb .main-svg").first).to_be_visible()
    screenshot(page, "07-device")

    export = server.api().get("/api/v1/export/calibrations").json()
    records = [r for r in export["records"] if r["calibration_id"] == calibration_id]
    assert [r["event"] for r in records] == ["approved"]
    assert records[0]["device_serial"] == SERIAL
    shown = page.locator("#current-values td[data-quantity=sensitivity]").first.inner_text()
    value, uncertainty = (float(part.split()[0]) for part in shown.split("\u00b1"))
    # The page rounds to the uncertainty's second figure: the export's value rounds the same.
    assert abs(records[0]["sensitivity"] - value) <= uncertainty / 10
    assert errors == []

"""The lab's day in the browser: log in as the operator, start a run from the form, watch it
live to the end without reloading, open the results; log in as QA and approve (a comment with
markup in it, shown literally and never run, on every page it appears); find the value in the
production export, and the whole story in the admin page's audit log."""
from __future__ import annotations

from playwright.sync_api import Page, expect

from tests.pages.conftest import (
    ADMIN,
    OPERATOR,
    QA,
    STATION,
    choose_profile,
    log_in,
    log_out,
    screenshot,
)

SERIAL = "WIMU-0042"
# Markup a reviewer might paste; if any page ran it, window.__xss would be set.
COMMENT = 'Fit clean <script>window.__xss = 1</script><img src=x onerror="window.__xss = 2">'


def assert_shown_literally(page: Page, locator: str) -> None:
    expect(page.locator(locator).first).to_contain_text(COMMENT)
    assert page.evaluate("window.__xss") is None, "a comment's markup ran on " + page.url


def test_start_watch_review_approve_export(page: Page, server, station):
    errors = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.goto(server.url + "/")
    page.wait_for_url("**/login?next=%2F")  # no page without a login
    log_in(page, server, OPERATOR)
    expect(page.get_by_test_id("who")).to_contain_text(f"{OPERATOR} operator")
    expect(page.get_by_test_id(f"station-{STATION}").get_by_test_id("light-connection")) \
        .to_have_text("connected")
    screenshot(page, "01-dashboard")

    page.goto(server.url + "/runs/new")
    page.select_option("#station", STATION)
    page.fill("#device_serial", SERIAL.lower())  # a scanner types, then Enter
    page.press("#device_serial", "Enter")
    expect(page.locator("#serial-feedback")).to_contain_text("New unit")
    expect(page.locator("#profile")).to_be_focused()
    choose_profile(page, "quick")
    page.fill("#orientation", "+z")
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
    # quick: 8 steps, each once, step 0 included (no gap, no duplicate).
    indices = page.locator("#live-steps tr[data-step-index]").evaluate_all(
        "rows => rows.map(row => Number(row.dataset.stepIndex))")
    assert sorted(indices) == list(range(8))
    expect(page.get_by_test_id("abort")).to_have_count(0)  # nothing left to abort
    expect(page.get_by_test_id("packets-accepted")).not_to_have_text("\u2014")
    # The table-rate chart holds the whole run: samples from every step, up to +-300 deg/s.
    rates = page.evaluate("document.getElementById('live-rate').data[0].y")
    assert len(rates) >= 8 * 50 and min(rates) < -250 and max(rates) > 250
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

    expect(page.get_by_test_id("review-needs-role")).to_be_visible()  # operators do not approve
    expect(page.locator("button[value=approved]")).to_have_count(0)
    log_out(page)
    log_in(page, server, QA, next_path=f"/runs/{run_id}")
    calibration_id = int(page.locator("form.review-form").get_attribute("id").split("-")[1])
    page.fill(f"#comment-{calibration_id}", COMMENT)
    page.locator(f"#review-{calibration_id} button[value=approved]").click()
    expect(page.locator("#run-calibration")).to_contain_text(f"approved by {QA}")
    assert_shown_literally(page, "#run-calibration")
    screenshot(page, "06-run-approved")

    page.goto(server.url + f"/devices/{SERIAL}")
    expect(page.locator("#current-values")).to_contain_text("gyro_z_440")
    expect(page.locator("#trend-zero_offset_lsb .main-svg").first).to_be_visible()
    assert_shown_literally(page, f"#calibration-{calibration_id}")
    # The review controls stay inside the table at the lab monitor's width.
    table = page.locator(".calibrations").first.bounding_box()
    card = page.locator(".run-card").first.bounding_box()
    assert table["x"] + table["width"] <= card["x"] + card["width"]
    toggle = page.locator("[data-toggles]").last
    toggle.click()
    expect(page.locator(f"#{toggle.get_attribute('data-toggles')} button[value=approved]")) \
        .to_be_visible()
    screenshot(page, "07-device")

    export = server.api().get("/api/v1/export/calibrations").json()
    records = [r for r in export["records"] if r["calibration_id"] == calibration_id]
    assert [r["event"] for r in records] == ["approved"]
    assert records[0]["device_serial"] == SERIAL
    shown = page.locator("#current-values td[data-quantity=sensitivity]").first.inner_text()
    value, uncertainty = (float(part.split()[0]) for part in shown.split("\u00b1"))
    # The page rounds to the uncertainty's second figure: the export's value rounds the same.
    assert abs(records[0]["sensitivity"] - value) <= uncertainty / 10

    log_out(page)
    log_in(page, server, ADMIN, next_path="/admin")
    audit = page.locator("#audit-log")
    for action, actor, subject in (("start", OPERATOR, f"run:{run_id}"),
                                   ("review", QA, f"calibration:{calibration_id}"),
                                   ("export", ADMIN, None)):
        selector = f"tr[data-action={action}][data-actor={actor}]" + (
            f"[data-subject='{subject}']" if subject else "")
        expect(audit.locator(selector).first).to_be_visible()
    assert_shown_literally(page, f"#audit-log tr[data-subject='calibration:{calibration_id}']")
    screenshot(page, "16-admin")
    page.goto(server.url + "/devices?serial=" + "%3Cscript%3Ewindow.__xss%3D3%3C%2Fscript%3E")
    expect(page.locator("main")).to_contain_text("<SCRIPT>WINDOW.__XSS=3</SCRIPT>")
    assert page.evaluate("window.__xss") is None
    assert errors == []

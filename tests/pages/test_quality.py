"""The lab's quality system in the browser, against real `wimucal serve`, `simulate` and
`agent` processes: an out-of-date turntable refuses a run with the reason on the start form,
an admin overrides it (audited), QA approves and downloads the certificate PDF, whose text
(pdftotext) carries the values, uncertainties, reference equipment and approver; QA edits a
limit on the limits page (audited) and a re-analysis is judged by the new version."""
from __future__ import annotations

import re
import subprocess
from datetime import date, timedelta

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
from tests.processes import system_tool, wait_until

SERIAL = "WIMU-0314"
RUN_TIMEOUT_S = 120.0


def _register_overdue_turntable(api) -> None:
    added = api.post("/equipment", data={"station": STATION, "kind": "turntable",
                                         "identifier": "Newmark NSC-1S #4411"})
    assert added.status_code in (200, 303), added.text
    [item] = api.get("/api/v1/equipment").json()
    recorded = api.post(f"/equipment/{item['id']}/calibrations", data={
        "certificate_number": "NSC-2025-0007", "calibrated_by": "National Rate Lab",
        "calibrated_on": (date.today() - timedelta(days=400)).isoformat(),
        "interval_days": "365"})
    assert recorded.status_code in (200, 303), recorded.text


def _fill_start_form(page: Page) -> None:
    page.select_option("#station", STATION)
    page.fill("#device_serial", SERIAL)
    choose_profile(page, "quick")
    page.fill("#orientation", "+z")


def _finished(api, run_id: int):
    run = api.get(f"/api/v1/runs/{run_id}").json()
    return run if run["status"] in ("completed", "aborted", "error") else None


def test_refusal_override_and_certificate(page: Page, server, station, tmp_path):
    api = server.api()
    _register_overdue_turntable(api)
    log_in(page, server, OPERATOR, next_path="/runs/new")
    _fill_start_form(page)
    page.get_by_test_id("start").click()
    expect(page.get_by_test_id("error-station")).to_contain_text(
        "NSC-2025-0007 fell due on")
    expect(page.get_by_test_id("reference-override")).to_have_count(0)  # not an admin
    screenshot(page, "20-start-refused-reference")
    assert api.get("/api/v1/runs").json() == []

    log_out(page)
    log_in(page, server, ADMIN, next_path="/runs/new")
    _fill_start_form(page)
    page.get_by_test_id("start").click()
    page.get_by_test_id("reference-override").fill("customer deadline; table re-checked")
    page.get_by_test_id("start").click()
    expect(page).to_have_url(re.compile(r".*/runs/\d+/live$"))
    run_id = int(page.url.rstrip("/").split("/")[-2])
    run = wait_until(lambda: _finished(api, run_id), RUN_TIMEOUT_S, f"run {run_id}")
    assert run["status"] == "completed", run
    page.goto(server.url + "/admin")
    expect(page.locator(f"#audit-log tr[data-action=reference-override][data-actor={ADMIN}]"
                        f"[data-subject='run:{run_id}']")).to_be_visible()

    log_out(page)
    log_in(page, server, QA, next_path=f"/runs/{run_id}")
    calibration_id = int(page.locator("form.review-form").get_attribute("id").split("-")[1])
    page.locator(f"#review-{calibration_id} button[value=approved]").click()
    expect(page.locator("#run-calibration")).to_contain_text(f"approved by {QA}")
    calibration = api.get(f"/api/v1/calibrations/{calibration_id}").json()
    channel = calibration["channel"]
    page.goto(server.url + f"/devices/{SERIAL}")
    with page.expect_download() as download:
        page.get_by_test_id(f"certificate-pdf-{channel}").click()
    path = tmp_path / "certificate.pdf"
    download.value.save_as(path)
    # Reading order, whitespace folded: a table cell wrapped onto two lines reads as one.
    text = " ".join(subprocess.run([system_tool("pdftotext"), str(path), "-"], check=True,
                                   capture_output=True, text=True).stdout.split())
    number = f"WC-{calibration_id:06d}"
    assert number in download.value.suggested_filename
    for expected in (number, SERIAL, "NSC-2025-0007", "National Rate Lab", QA,
                     "customer deadline", "k = 2"):
        assert expected in text, (expected, text)
    # U is the budget's expanded uncertainty (Type A and B, k = 2), never less than 2 x the
    # fit's standard error.
    expanded = {b["quantity"]: b["expanded"] for b in calibration["result"]["budgets"]}
    for label, value, stderr, u in (("Sensitivity", calibration["sensitivity"],
                                     calibration["sensitivity_stderr"], expanded["sensitivity"]),
                                    ("Zero offset", calibration["zero_offset_lsb"],
                                     calibration["zero_offset_stderr"],
                                     expanded["zero_offset_lsb"])):
        assert u >= 2 * stderr
        shown = re.search(rf"{label}\s+(-?[\d.]+) ± ([\d.]+)", text)
        assert shown, (label, text)
        assert abs(float(shown.group(1)) - value) <= u / 10
        assert abs(float(shown.group(2)) - u) <= 0.05 * u
    page.get_by_test_id(f"certificate-{channel}").click()
    expect(page.get_by_test_id("approver")).to_have_text(QA)
    screenshot(page, "21-certificate")


def test_limits_round_trip_and_a_reanalysis_judged_by_the_new_version(page: Page, server,
                                                                      station):
    api = server.api()
    created = api.post("/api/v1/runs", json={"station": STATION, "device_serial": SERIAL,
                                             "profile": "quick", "orientation": "+z"})
    assert created.status_code == 201, created.text
    run_id = created.json()["id"]
    run = wait_until(lambda: _finished(api, run_id), RUN_TIMEOUT_S, f"run {run_id}")
    gyro = next(c for c in run["calibrations"] if c["channel"] == "gyro_z_440")
    assert gyro["sensitivity"] < 4.091 - 0.1  # passes the seeded limit

    log_in(page, server, QA, next_path="/limits")
    row = page.locator("#limits tr[data-glob='gyro_*_440'][data-quantity=sensitivity]")
    high = f"{gyro['sensitivity'] - 0.05:.3f}"  # the unit now fails the gain limit
    row.locator("input[data-field=high]").fill(high)
    page.fill("#limits-comment", "tighter gain limit for the new gyro lot")
    page.get_by_test_id("save-limits").click()
    expect(page.get_by_test_id("limits-saved")).to_contain_text("version 2")
    expect(page.get_by_test_id("limits-version")).to_have_text("version 2")
    expect(row.locator("input[data-field=high]")).to_have_value(high)
    screenshot(page, "22-limits-edited")

    page.goto(server.url + f"/runs/{run_id}?calibration={gyro['id']}")
    values = page.locator("#calibration-values tr[data-label=Sensitivity]")
    expect(values.locator(".badge")).to_have_attribute("data-outcome", "pass")  # v1's verdict
    expect(page.get_by_test_id(f"limits-version-{gyro['id']}")).to_have_text("limits v1")
    page.get_by_test_id("reanalyse").click()  # a plain form post, answered with a redirect

    def newest_version():
        versions = [c for c in api.get(f"/api/v1/runs/{run_id}/calibrations").json()
                    if c["channel"] == "gyro_z_440" and c["version"] == 2]
        return versions[0]["id"] if versions else None
    newest = wait_until(newest_version, 60, "the re-analysis")
    page.goto(server.url + f"/runs/{run_id}?calibration={newest}")
    expect(page.get_by_test_id(f"limits-version-{newest}")).to_have_text("limits v2")
    expect(values.locator(".badge")).to_have_attribute("data-outcome", "fail")
    screenshot(page, "23-reanalysed-new-limits")

    log_out(page)
    log_in(page, server, ADMIN, next_path="/admin")
    expect(page.locator(f"#audit-log tr[data-action=limits-edit][data-actor={QA}]"
                        "[data-subject='limits:v2']")).to_be_visible()
    page.goto(server.url + "/quality")
    expect(page.locator("#yield-chart .main-svg").first).to_be_visible()
    screenshot(page, "24-yield-cpk")

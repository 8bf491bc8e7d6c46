"""The start form refuses what it cannot run, beside the field concerned: missing and
malformed values, an offline station, a busy one. Also the reference pages' screenshots."""
from __future__ import annotations

from playwright.sync_api import Page, expect

from app.contracts.profiles import get_profile
from tests.pages.conftest import OPERATOR, STATION, choose_profile, log_in, screenshot, wait_until


def test_errors_and_an_offline_station(page: Page, server):
    log_in(page, server, OPERATOR, next_path="/runs/new")
    page.get_by_test_id("start").click()
    expect(page.get_by_test_id("error-station")).to_contain_text("Choose the station")
    expect(page.get_by_test_id("error-device_serial")).to_contain_text("Scan or type")
    page.select_option("#station", STATION)
    page.fill("#device_serial", "WIMU 7!")
    page.fill("#orientation", "+q")
    choose_profile(page, "acctst")  # radius now required
    expect(page.locator("label[for=radius_m]")).to_contain_text("required")
    page.get_by_test_id("start").click()
    expect(page.get_by_test_id("error-station")).to_contain_text("offline")
    expect(page.get_by_test_id("error-device_serial")).to_contain_text("expected 1-32")
    expect(page.get_by_test_id("error-orientation")).to_contain_text("+x -x +y -y +z -z")
    expect(page.get_by_test_id("error-radius_m")).to_contain_text("radius in metres")
    screenshot(page, "11-start-form-errors")
    runs = server.api().get("/api/v1/runs").json()
    assert runs == []  # nothing refused left a run behind

    for path, name in (("/stations", "12-stations"), ("/profiles", "13-profiles"),
                       ("/limits", "14-limits"), ("/devices", "15-search")):
        page.goto(server.url + path)
        screenshot(page, name)
    expect(page.locator("#limits, .empty").first).to_be_visible()


def test_a_busy_station_is_refused(page: Page, server, station):
    run = server.api().post("/api/v1/runs", json={
        "station": STATION, "device_serial": "WIMU-0200", "profile": "gyrfine",
        "orientation": "+z"}).json()
    log_in(page, server, OPERATOR, next_path=f"/runs/new?station={STATION}")
    page.fill("#device_serial", "WIMU-0201")
    page.get_by_test_id("start").click()
    expect(page.get_by_test_id("error-station")).to_contain_text(f"busy with run {run['id']}")
    server.api().post(f"/api/v1/runs/{run['id']}/abort", json={})


def test_what_is_typed_while_the_profile_reloads_is_kept(page: Page, server):
    """The profile's answer swaps in its hint and the radius label, never the fields: the
    answer is held back here until the operator has typed, as on a slow network."""
    log_in(page, server, OPERATOR, next_path="/runs/new")
    held = []
    page.route("**/runs/new?*", held.append)
    page.select_option("#profile", "acctst")
    page.fill("#orientation", "-y,+x")
    page.fill("#radius_m", "0.1")
    wait_until(lambda: held or page.wait_for_timeout(20), timeout_s=20.0,
               what="the profile request")
    held[0].continue_()
    expect(page.get_by_test_id("profile-hint")).to_have_text(get_profile("acctst").description)
    expect(page.locator("label[for=radius_m]")).to_contain_text("required")
    expect(page.locator("#orientation")).to_have_value("-y,+x")
    expect(page.locator("#radius_m")).to_have_value("0.1")

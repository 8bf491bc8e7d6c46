"""Who may see and do what on the pages: a login for every page and stream, the role for
every form post, the session's CSRF token on every post, and controls shown only to the
roles that can use them. In-process (TestClient) on both databases, with tests/app's fixtures.
"""
from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

from app.auth import csrf

PAGES = ["/", "/runs/new", "/runs/new/serial?device_serial=W-1", "/runs/1", "/runs/1/live",
         "/runs/1/download/csv", "/devices", "/devices/WIMU-0001", "/stations", "/profiles",
         "/limits", "/admin"]
STREAMS = ["/live/runs/1", "/live/dashboard", "/live/stations"]


def _run_page(client: TestClient, run_id: int) -> str:
    response = client.get(f"/runs/{run_id}")
    assert response.status_code == 200
    return response.text


def _calibration_id(page: str) -> int:
    return int(re.search(r'id="review-(\d+)"', page).group(1))


@pytest.mark.parametrize("url", PAGES)
def test_a_page_without_login_goes_to_the_login_form(client, url):  # noqa: F811
    page = client.get(url, headers={"Accept": "text/html"}, follow_redirects=False)
    assert page.status_code == 303
    assert page.headers["location"].startswith("/login?next=%2F")
    htmx = client.get(url, headers={"HX-Request": "true"}, follow_redirects=False)
    assert htmx.status_code == 200 and htmx.headers["HX-Redirect"].startswith("/login?next=")
    login = client.get(page.headers["location"])
    assert login.status_code == 200 and 'data-testid="login-form"' in login.text


@pytest.mark.parametrize("url", STREAMS)
def test_a_live_stream_without_login_is_refused(client, url):  # noqa: F811
    # 401, not a redirect: EventSource stops instead of retrying against the login form.
    assert client.get(url, headers={"Accept": "text/event-stream"}).status_code == 401


def test_the_header_names_the_user_their_role_and_carries_the_csrf_token(client_as):  # noqa: F811
    client = client_as("qa", "quinn")
    page = client.get("/").text
    token = client.headers[csrf.CSRF_HEADER]
    assert f'<meta name="csrf-token" content="{token}">' in page
    assert f'hx-headers=\'{{"X-CSRF-Token": "{token}"}}\'' in page
    assert 'data-testid="username">quinn<' in page and 'data-testid="role">qa<' in page
    assert f'name="csrf_token" value="{token}"' in page  # the logout form


@pytest.mark.parametrize("url, form", [
    ("/runs/new", {"station": "bench-1", "device_serial": "W-1", "profile": "quick",
                   "orientation": "+z"}),
    ("/runs/{run_id}/abort", {}),
    ("/runs/{run_id}/reanalyse", {"method": "slope"}),
    ("/calibrations/{calibration_id}/review", {"state": "approved"}),
    ("/admin/stations/bench-1/revoke", {}),
    ("/logout", {}),
])
def test_a_post_without_the_csrf_token_is_refused(client_as, completed_run, url,  # noqa: F811
                                                  form):
    admin = client_as("admin")
    run_id = completed_run()
    calibration_id = _calibration_id(_run_page(admin, run_id))
    del admin.headers[csrf.CSRF_HEADER]
    target = url.format(run_id=run_id, calibration_id=calibration_id)
    refused = admin.post(target, data=form, follow_redirects=False)
    assert refused.status_code == 403 and "CSRF" in refused.json()["detail"]
    wrong = admin.post(target, data={**form, "csrf_token": "not-the-token"},
                       follow_redirects=False)
    assert wrong.status_code == 403
    assert "approved" not in _run_page(admin, run_id).split("QA review")[1][:400]


def test_a_plain_form_may_send_the_token_as_a_field(client_as, completed_run):  # noqa: F811
    qa = client_as("qa", "quinn")
    run_id = completed_run()
    calibration_id = _calibration_id(_run_page(qa, run_id))
    token = qa.headers.pop(csrf.CSRF_HEADER)
    done = qa.post(f"/calibrations/{calibration_id}/review", follow_redirects=False,
                   data={"state": "approved", "csrf_token": token, "next": f"/runs/{run_id}"})
    assert done.status_code == 303
    assert "approved</span> by quinn" in _run_page(qa, run_id)


def test_an_operator_cannot_approve_and_qa_can(client_as, completed_run):  # noqa: F811
    operator, qa = client_as("operator", "ann"), client_as("qa", "quinn")
    run_id = completed_run()
    qa_page = _run_page(qa, run_id)
    calibration_id = _calibration_id(qa_page)
    operator_page = _run_page(operator, run_id)
    assert 'value="approved"' not in operator_page and 'class="review-form"' not in operator_page
    assert "needs the QA role" in operator_page
    assert 'id="reanalyse-form"' not in operator_page and 'id="reanalyse-form"' in qa_page
    device = operator.get("/devices/WIMU-0001").text
    assert 'value="approved"' not in device and "<th>Review</th>" not in device
    assert "<th>Review</th>" in qa.get("/devices/WIMU-0001").text

    refused = operator.post(f"/calibrations/{calibration_id}/review",
                            data={"state": "approved"}, follow_redirects=False)
    assert refused.status_code == 403 and "qa role" in refused.json()["detail"]
    assert operator.post(f"/runs/{run_id}/reanalyse", data={"method": "slope"}).status_code \
        == 403
    approved = qa.post(f"/calibrations/{calibration_id}/review", follow_redirects=False,
                       data={"state": "approved", "comment": "fine", "next": f"/runs/{run_id}"})
    assert approved.status_code == 303 and approved.headers["location"] == f"/runs/{run_id}"
    assert "approved</span> by quinn" in _run_page(qa, run_id)
    reanalysed = qa.post(f"/runs/{run_id}/reanalyse", data={"method": "slope"},
                         follow_redirects=False)
    assert reanalysed.status_code == 303
    versions = _run_page(qa, run_id).split('id="versions"')[1]
    assert "<td>quinn</td>" in versions  # the re-analysis is recorded as the logged-in user


def test_qa_cannot_start_or_abort_and_sees_why(client_as, completed_run):  # noqa: F811
    qa = client_as("qa")
    run_id = completed_run()
    form = qa.get("/runs/new").text
    assert 'data-testid="start" disabled' in form and "needs the operator role" in form
    assert 'name="operator"' not in form  # the logged-in user is the operator
    assert qa.post("/runs/new", data={"station": "bench-1"}).status_code == 403
    assert qa.post(f"/runs/{run_id}/abort").status_code == 403
    assert "Start a run here" not in qa.get("/stations").text


def test_a_finished_run_shows_no_abort_button(client_as, completed_run):  # noqa: F811
    live = client_as("operator").get(f"/runs/{completed_run()}/live").text
    assert 'data-testid="abort"' not in live and 'data-testid="abort-card-finished"' in live
    assert "1200" in live  # the packet count the capture wrote in run.json


def test_the_admin_page_is_for_admins(client_as, completed_run):  # noqa: F811
    run_id = completed_run()
    for role in ("operator", "qa"):
        assert client_as(role).get("/admin").status_code == 403
    admin = client_as("admin", "root")
    page = admin.get("/admin").text
    assert 'data-username="root"' in page and 'data-station="bench-1"' in page
    assert f'data-action="start" data-actor="tester" data-subject="run:{run_id}"' in page
    revoked = admin.post("/admin/stations/bench-1/revoke", follow_redirects=False)
    assert revoked.status_code == 303
    page = admin.get("/admin", params={"action": "station-revoke"}).text
    assert 'data-action="station-revoke" data-actor="root" data-subject="station:bench-1"' \
        in page and 'data-action="start"' not in page
    assert 'data-testid="revoke-station-bench-1"' not in page

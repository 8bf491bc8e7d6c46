"""The Content-Security-Policy in a real Chromium: the pages (htmx, plotly charts, forms) load
and work with nothing refused, and what the policy exists to stop is refused: an injected
inline script does not run; htmx is configured never to eval. (Every browser test also fails
on any refusal: the `page` fixture in conftest.py.)"""
from __future__ import annotations

from playwright.sync_api import Browser, expect

from tests.pages.conftest import ADMIN, PAGE_TIMEOUT_MS, choose_profile, csp_violation, log_in


def test_pages_load_with_nothing_refused_and_injected_script_is_refused(browser: Browser,
                                                                         server):
    context = browser.new_context()
    page = context.new_page()
    page.set_default_timeout(PAGE_TIMEOUT_MS)
    violations: list[str] = []
    page.on("console", lambda message: violations.append(v) if (v := csp_violation(message))
            else None)
    try:
        response = page.goto(server.url + "/login")
        assert response is not None
        policy = response.headers["content-security-policy"]
        assert "script-src 'self'" in policy and "frame-ancestors 'none'" in policy
        log_in(page, server, ADMIN)
        page.goto(server.url + "/profiles")  # plotly charts, drawn by static/js/wimucal.js
        expect(page.locator("[data-figure] .main-svg").first).to_be_visible()
        page.goto(server.url + "/runs/new")  # htmx re-renders the form as it is filled in
        choose_profile(page, "quick")
        assert violations == [], violations

        with page.expect_console_message(lambda m: csp_violation(m) is not None):
            page.evaluate("""() => {
                const script = document.createElement("script");
                script.textContent = "window.__inline_ran = true";
                document.head.appendChild(script);
            }""")
        assert page.evaluate("window.__inline_ran") is None
        # htmx read its meta tag: it never evaluates attribute code (no unsafe-eval needed).
        assert page.evaluate("[htmx.config.allowEval, htmx.config.includeIndicatorStyles]") \
            == [False, False]
    finally:
        context.close()

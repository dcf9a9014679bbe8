"""Chromium logs in, sees the live dashboard update, and renders the analysis page."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from server import simulate
from tests.admin.conftest import ADMIN_PASSWORD, ThreadServer


@pytest.mark.browser
def test_login_dashboard_and_analysis(
    live_app: Callable[..., ThreadServer], chromium_path: str, chromium_args: list[str]
) -> None:
    from playwright.sync_api import sync_playwright

    with live_app() as server:
        report = simulate.run(server.base_url, 3, observer="model", seed=1, timeout_s=120)
        assert report.completed == 3
        excluded = report.participants[0].session_id
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium_path, args=chromium_args)
            page = browser.new_page()
            problems: list[str] = []
            page.on("pageerror", lambda e: problems.append(str(e)))
            page.on(
                "console",
                lambda m: (
                    problems.append(m.text)
                    if m.type == "error" and "Content Security Policy" in m.text
                    else None
                ),
            )
            # Any failed request but the browser's own favicon probe is a problem (CSP, 404 asset).
            page.on(
                "response",
                lambda r: (
                    problems.append(f"{r.status} {r.url}")
                    if r.status >= 400 and not r.url.endswith("/favicon.ico")
                    else None
                ),
            )
            page.goto(f"{server.base_url}/admin")
            assert page.url.endswith("/admin/login")
            page.fill("[data-testid=admin-password]", ADMIN_PASSWORD)
            page.click("[data-testid=admin-login]")
            page.wait_for_url(f"{server.base_url}/admin")
            assert page.locator("#sessions tbody tr").count() == 3
            stamp = page.text_content("#updated")
            # The poller (static/admin/dashboard.js) refreshes the table every 5 s.
            page.wait_for_function(
                "s => document.getElementById('updated').textContent !== s",
                arg=stamp,
                timeout=15000,
            )
            assert page.locator("#sessions tbody tr").count() == 3
            page.goto(f"{server.base_url}/admin/analysis")
            assert page.locator("[data-testid=table1] tbody tr").count() == 3 * (2 + 1)
            cat = page.locator("tr[data-policy=mdp_s][data-maze='⊕'] td").all_text_contents()
            assert cat[-2] == "3"  # n participants
            # Exclude one participant by hand (dashboard form), then switch the rule off and on.
            page.goto(f"{server.base_url}/admin")
            page.fill("[data-testid=exclusion-form] input[name=session_id]", "not-a-session")
            page.fill("[data-testid=exclusion-form] input[name=reason]", "typo")
            page.click("[data-testid=exclude]")
            assert "no session with id" in page.text_content("[data-testid=exclusion-error]")
            page.fill("[data-testid=exclusion-form] input[name=session_id]", excluded)
            page.fill("[data-testid=exclusion-form] input[name=reason]", "pressed at random")
            page.click("[data-testid=exclude]")
            assert "exclude: session" in page.text_content("[data-testid=message]")
            page.goto(f"{server.base_url}/admin/analysis")
            cat = page.locator("tr[data-policy=mdp_s][data-maze='⊕'] td").all_text_contents()
            assert cat[-2] == "2"
            assert "1:" in page.text_content("tr[data-rule=manual] td.removed")
            assert "pressed at random" in page.text_content("[data-testid=excluded]")
            page.select_option("[data-testid=opt-manual]", "false")
            page.click("[data-testid=analysis-apply]")
            page.wait_for_url("**manual=false**")
            cat = page.locator("tr[data-policy=mdp_s][data-maze='⊕'] td").all_text_contents()
            assert cat[-2] == "3"
            assert page.text_content("tr[data-rule=manual] td.removed").strip() == "0"
            assert page.locator("svg.heatmap").count() == 3 * 2 * 4
            assert page.locator("[data-testid=questionnaire-chart] svg rect.bar").count() == 9
            assert page.locator("[data-testid=orderings-anticipation] tbody tr").count() >= 1
            page.click("[data-testid=logout]")
            page.wait_for_url(f"{server.base_url}/admin/login")
            browser.close()
            assert not problems, problems

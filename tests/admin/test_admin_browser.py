"""Chromium logs in, sees the live dashboard update, renders the analysis page, excludes a
participant by hand and switches the manual rule off and on (tests/admin/conftest.py
`live_study`: one live study and one browser for the module)."""

from __future__ import annotations

from typing import Any

import pytest

from tests.admin.conftest import LiveStudy

pytestmark = pytest.mark.browser


def test_login_dashboard_and_analysis(admin_page: Any, live_study: LiveStudy) -> None:
    page = admin_page
    base = live_study.base_url
    excluded = live_study.report.participants[0].session_id
    assert page.locator("#sessions tbody tr").count() == 5
    stamp = page.get_attribute("#updated time", "datetime")
    # The poller (static/admin/dashboard.js) refreshes the live parts every 5 s.
    page.wait_for_function(
        "s => document.querySelector('#updated time').getAttribute('datetime') !== s",
        arg=stamp,
        timeout=15000,
    )
    assert page.locator("#sessions tbody tr").count() == 5
    page.goto(f"{base}/admin/analysis")
    assert page.locator("[data-testid=table1] tbody tr").count() == 3 * (2 + 1)
    cat = page.locator("tr[data-policy=mdp_s][data-maze='⊕'] td").all_text_contents()
    assert cat[-2] == "5"  # n participants
    # Exclude one participant by hand (dashboard form), then switch the rule off and on.
    page.goto(f"{base}/admin")
    page.fill("[data-testid=exclusion-form] input[name=session_id]", excluded)
    page.fill("[data-testid=exclusion-form] input[name=reason]", "pressed at random")
    page.click("[data-testid=exclude]")
    assert "exclude: session" in page.text_content("[data-testid=message]")
    page.goto(f"{base}/admin/analysis")
    cat = page.locator("tr[data-policy=mdp_s][data-maze='⊕'] td").all_text_contents()
    assert cat[-2] == "4"
    assert "1:" in page.text_content("tr[data-rule=manual] td.removed")
    assert "pressed at random" in page.text_content("[data-testid=excluded]")
    page.select_option("[data-testid=opt-manual]", "false")
    page.click("[data-testid=analysis-apply]")
    page.wait_for_url("**manual=false**")
    cat = page.locator("tr[data-policy=mdp_s][data-maze='⊕'] td").all_text_contents()
    assert cat[-2] == "5"
    assert page.text_content("tr[data-rule=manual] td.removed").strip() == "0"
    # the heatmaps in their maze's section, conditions side by side: the error rates in the
    # page, the other kinds folded and fetched when opened (3 conditions x 2 mazes x 4 kinds)
    assert page.locator("svg.heatmap").count() == 3 * 2
    assert page.locator("section.maze[data-maze=S1] details[data-kind=error] svg").count() == 3
    assert page.locator("details.kind[open]").count() == 2
    for kind in ("rt", "reflex", "model"):
        page.check(f"[data-testid=kind-switch] input[data-kind={kind}]")
    page.wait_for_function("() => document.querySelectorAll('svg.heatmap').length === 24")
    assert page.locator("section.maze[data-maze=S2] details[data-kind=model] svg").count() == 3
    assert page.locator("[data-testid=questionnaire-chart] svg rect.bar").count() == 9
    assert page.locator("[data-testid=orderings-anticipation] tbody tr").count() >= 1
    # one name per condition: the labels, never the policy keys or the paper's letters
    body = page.text_content("#table1-section") + page.text_content("#rankings")
    assert "MDP-s" in body and "pOAMDP" in body
    assert "mdp_s" not in body and "pred_action" not in body
    page.click("[data-testid=logout]")
    page.wait_for_url(f"{base}/admin/login")
    assert not page.problems, page.problems

"""Two studies in one Chromium browser (docs/studies.md "Participant URLs"): a study made in the
admin, opened, and taken at /s/{slug}/ to its completion while the same browser is midway through
the default study at /; each page talks to its own API, each keeps its own session."""

from __future__ import annotations

from typing import Any

import httpx

from tests.browser.conftest import SHORT_CONFIG
from tests.browser.driver import Driver
from tests.browser.test_study import participant

ADMIN = {"Authorization": "Bearer browser-test-admin-token-91c2d"}  # tests/browser/conftest.py
SLUG = "short-browser-second-v1"


def test_one_browser_two_studies(browser_context: Any, short_server: Any) -> None:
    text = SHORT_CONFIG.read_text(encoding="utf-8").replace('id = "short-v1"', f'id = "{SLUG}"', 1)
    text = text.replace('title = "Predict the robot (short test)"', 'title = "Second study"', 1)
    base = short_server.base_url
    r = httpx.post(f"{base}/api/admin/studies", headers=ADMIN, json={"config_toml": text})
    assert r.status_code in (201, 409), r.text  # 409: a rerun against the same server
    httpx.post(f"{base}/api/admin/studies/{SLUG}/open", headers=ADMIN)

    pid = participant("two-studies")
    errors: list[str] = []
    first = browser_context.new_page()
    first.on("pageerror", lambda exc: errors.append(str(exc)))
    first.goto(f"{base}/?participant={pid}")
    default = Driver(first)
    assert default.run_until("maze") == "maze"
    default.step()  # one prediction in the default study

    second = browser_context.new_page()
    second.on("pageerror", lambda exc: errors.append(str(exc)))
    api_calls: list[str] = []
    second.on("request", lambda req: api_calls.append(req.url) if "/api/" in req.url else None)
    second.goto(f"{base}/s/{SLUG}/?participant={pid}")
    assert second.title() == "Second study"
    driver = Driver(second)
    assert driver.run_until() == "complete"
    assert api_calls and all(u.startswith(f"{base}/s/{SLUG}/api/") for u in api_calls), api_calls
    second.wait_for_selector("[data-testid=saving]", state="hidden")

    rows = short_server.query(
        "SELECT studies.config_id, sessions.status FROM sessions"
        " JOIN participants ON participants.id = sessions.participant_id"
        " JOIN studies ON studies.id = participants.study_id"
        " WHERE participants.external_id = ?",
        (pid,),
    )
    assert {tuple(r) for r in rows} == {("short-v1", "in_progress"), (SLUG, "completed")}
    pk = short_server.query(
        "SELECT sessions.id FROM sessions JOIN participants ON participants.id ="
        " sessions.participant_id JOIN studies ON studies.id = participants.study_id"
        " WHERE participants.external_id = ? AND studies.config_id = ?",
        (pid, SLUG),
    )[0]["id"]
    stored = short_server.query("SELECT COUNT(*) AS n FROM predictions WHERE session_id = ?", (pk,))
    assert stored[0]["n"] == len(driver.pressed)

    # Back to the default study's tab: it resumes its own session where it was.
    first.reload()
    assert default.run_until("maze") == "maze"
    prompt = default.predict()
    assert prompt.block >= 0
    assert errors == []

"""A study paused while a participant reads its consent page, in Chromium: "I agree" shows the
server's polite text and stores nothing; a reload shows the paused page; reopened, it starts."""

from __future__ import annotations

from typing import Any

import httpx

from server.participant.availability import REFUSALS
from tests.browser.conftest import SHORT_CONFIG
from tests.browser.test_study import open_study, participant

ADMIN = {"Authorization": "Bearer browser-test-admin-token-91c2d"}  # tests/browser/conftest.py


def test_pausing_refuses_a_consent_in_flight_politely(
    page: Any, live_servers: Any, tmp_path_factory: Any
) -> None:
    config = tmp_path_factory.mktemp("status") / "short-status.toml"
    text = SHORT_CONFIG.read_text(encoding="utf-8")
    config.write_text(text.replace('id = "short-v1"', 'id = "short-status-v1"', 1), "utf-8")
    server = live_servers(config)
    pid = participant("paused")
    open_study(page, server, pid)
    page.wait_for_selector("[data-testid=consent-accept]")

    r = httpx.post(f"{server.base_url}/api/admin/studies/short-status-v1/pause", headers=ADMIN)
    assert r.json() == {"status": "paused"}
    with page.expect_response(lambda r: r.url.endswith("/api/consent")) as refused:
        page.click("[data-testid=consent-accept]")
    assert refused.value.status == 409
    page.wait_for_selector("[data-testid=error]")
    assert page.inner_text("[data-testid=error]") == REFUSALS["paused"]
    ids = server.query("SELECT external_id FROM participants WHERE external_id = ?", (pid,))
    assert ids == []

    page.reload()
    page.wait_for_selector("main p")
    assert page.inner_text("main") == REFUSALS["paused"]

    r = httpx.post(f"{server.base_url}/api/admin/studies/short-status-v1/open", headers=ADMIN)
    assert r.json() == {"status": "open"}
    open_study(page, server, pid)
    with page.expect_response(lambda r: r.url.endswith("/api/consent")) as consent:
        page.click("[data-testid=consent-accept]")
    assert consent.value.status == 200
    assert page.query_selector("[data-testid=error]") is None
    ids = server.query("SELECT external_id FROM participants WHERE external_id = ?", (pid,))
    assert len(ids) == 1

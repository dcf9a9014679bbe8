"""POST /api/admin/pilot-links with the admin cookie: the CSRF token is required, and the
dashboard's button carries it (the bearer path is in tests/participant/test_pilot.py)."""

from __future__ import annotations

import re

from fastapi.testclient import TestClient

from tests.admin.conftest import BEARER, login


def test_pilot_links_need_the_csrf_token_with_the_cookie(client: TestClient) -> None:
    csrf = login(client)
    assert client.post("/api/admin/pilot-links").status_code == 403
    assert (
        client.post("/api/admin/pilot-links", headers={"X-CSRF-Token": "x" * 43}).status_code == 403
    )
    r = client.post("/api/admin/pilot-links", headers={"X-CSRF-Token": csrf})
    assert r.status_code == 200
    assert re.fullmatch(
        r"/\?participant=pilot-[0-9a-f]{12}&pilot=[A-Za-z0-9_.\-]+", r.json()["url"]
    )
    dashboard = client.get("/admin").text
    button = re.search(r'<button[^>]*data-testid="pilot-create"[^>]*>', dashboard)
    assert button and f'data-csrf="{csrf}"' in button.group(0)


def test_each_pilot_link_is_new(client: TestClient) -> None:
    urls = {client.post("/api/admin/pilot-links", headers=BEARER).json()["url"] for _ in range(3)}
    assert len(urls) == 3

"""Fixtures of the analysis tests: the admin app and client (tests/admin/conftest.py), and a real
export bundle of simulated participants."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest
from fastapi import FastAPI

from server import simulate
from tests.admin.conftest import BEARER, admin_app, client, live_app, new_client  # noqa: F401


@pytest.fixture
def bundle(client, admin_app: FastAPI, tmp_path: Path) -> Path:  # noqa: ANN001, F811
    """4 simulated participants, one more who only consented (an id a spreadsheet would run),
    a manual exclusion: exported as a bundle."""
    report = simulate.run(
        "http://testserver",
        4,
        observer="model",
        seed=9,
        transport_factory=lambda: httpx.ASGITransport(app=admin_app),
    )
    assert report.completed == 4, report.as_dict()
    half = new_client(admin_app)
    assert half.get("/", params={"participant": "-half+1"}).status_code == 200
    assert half.post("/api/consent", json={}).status_code == 200
    sid = report.participants[0].session_id
    r = client.post(
        "/api/admin/participants/exclude",
        json={"session_id": sid, "reason": "said they were distracted"},
        headers=BEARER,
    )
    assert r.status_code == 200, r.text
    r = client.get("/api/admin/export/bundle.zip", headers=BEARER)
    assert r.status_code == 200
    path = tmp_path / "bundle.zip"
    path.write_bytes(r.content)
    return path

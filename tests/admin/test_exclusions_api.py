"""Manual exclusions, pilot sessions and the new exports through the API, on SQLite and
PostgreSQL: exclude/include (token, cookie + CSRF, 404, 422), audit, the dashboard form's inline
errors, ?include=pilot, events.csv, the flags of predictions.csv, rt_ms rounded to 0.001 ms."""

from __future__ import annotations

import csv
import io
import re
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import select, update

from server import simulate
from server.app import create_app
from server.db.models import AuditRecord, ManualExclusion, ParticipantSession
from tests.admin.conftest import BEARER, login, make_settings, new_client


@pytest.fixture
def app(tmp_path: Path, database_url: str) -> Iterator[FastAPI]:
    app = create_app(make_settings(tmp_path, database_url=database_url))
    with TestClient(app):
        yield app


def csv_rows(c: TestClient, name: str, **params: str) -> list[dict[str, str]]:
    r = c.get(f"/api/admin/export/{name}.csv", headers=BEARER, params=params)
    assert r.status_code == 200, r.text
    return list(csv.DictReader(io.StringIO(r.text)))


def test_exclusions_pilots_and_exports(app: FastAPI) -> None:
    report = simulate.run(
        "http://testserver",
        3,
        observer="random",
        seed=4,
        transport_factory=lambda: httpx.ASGITransport(app=app),
    )
    assert report.completed == 3
    first, second, pilot = (p.session_id for p in report.participants)
    with app.state.services.sessionmaker() as db:
        db.execute(
            update(ParticipantSession)
            .where(ParticipantSession.public_id == pilot)
            .values(pilot=True)
        )
        db.commit()
    # A participant whose page lost the focus in block 1, maze 0.
    page = new_client(app)
    assert page.get("/", params={"participant": "blurry"}).status_code == 200
    assert page.post("/api/consent", json={}).status_code == 200  # a session exists from consent
    event = {"client_id": "8f0c1d7e-1111-4a4a-9b9b-000000000001", "kind": "blur", "block": 1,
             "maze_position": 0, "client_ts": 1234.56789012}  # fmt: skip
    assert page.post("/api/events", json=event).status_code == 200

    c = new_client(app)
    # ---- exclude / include by token ------------------------------------------------------
    r = c.post("/api/admin/participants/exclude", headers=BEARER,
               json={"session_id": first, "reason": "  reported a fire alarm  "})  # fmt: skip
    assert r.status_code == 200, r.text
    body = r.json()
    assert set(body) == {"session_id", "excluded", "reason", "at", "by"}
    assert body["session_id"] == first and body["excluded"] is True
    assert body["reason"] == "reported a fire alarm" and body["by"] == "admin-token"
    missing = c.post("/api/admin/participants/exclude", headers=BEARER,
                     json={"session_id": "no-such-session", "reason": "x"})  # fmt: skip
    assert missing.status_code == 404
    assert "no-such-session" in missing.json()["detail"]
    for bad in ({"session_id": first}, {"session_id": first, "reason": " "},
                {"session_id": first, "reason": "x", "extra": 1}):  # fmt: skip
        assert (
            c.post("/api/admin/participants/exclude", headers=BEARER, json=bad).status_code == 422
        )
    analysis = c.get("/api/admin/analysis.json", headers=BEARER).json()
    manual = [e for e in analysis["participants"]["excluded"] if e["rule"] == "manual"]
    assert [(e["session_id"], e["reason"]) for e in manual] == [(first, "reported a fire alarm")]
    assert analysis["participants"]["left_out"]["pilot"] == 1
    assert analysis["participants"]["with_data"] == 2  # the pilot is out of scope
    with_pilot = c.get("/api/admin/analysis.json", headers=BEARER, params={"include": "pilot"})
    assert with_pilot.json()["participants"]["with_data"] == 3
    assert c.get("/api/admin/analysis.json", headers=BEARER,
                 params={"include": "everything"}).status_code == 422  # fmt: skip

    # ---- the flags of predictions.csv and sessions.csv -----------------------------------
    preds = csv_rows(c, "predictions")
    assert {p["session_id"] for p in preds} == {first, second}  # no pilot by default
    assert {p["excluded"] for p in preds if p["session_id"] == first} == {"true"}
    assert {p["excluded_by"] for p in preds if p["session_id"] == first} == {"manual"}
    assert {p["excluded"] for p in preds if p["session_id"] == second} == {"false"}
    assert {p["session_status"] for p in preds} == {"completed"}
    assert {p["pilot"] for p in preds} == {"false"}
    for p in preds:
        for col in ("rt_ms", "onset_ts", "key_ts", "time_origin"):
            assert re.fullmatch(r"-?\d+(\.\d{1,3})?", p[col]), (col, p[col])
    all_preds = csv_rows(c, "predictions", include="pilot")
    assert {p["session_id"] for p in all_preds} == {first, second, pilot}
    assert {p["pilot"] for p in all_preds if p["session_id"] == pilot} == {"true"}
    sessions = {s["session_id"]: s for s in csv_rows(c, "sessions")}
    assert pilot not in sessions
    assert sessions[first]["excluded_by"] == "manual"
    assert sessions[first]["pilot"] == "false"
    # ---- events.csv -------------------------------------------------------------------------
    events = csv_rows(c, "events")
    blur = [e for e in events if e["participant_id"] == "blurry"]
    assert len(blur) == 1
    assert (
        blur[0]["kind"] == "blur" and blur[0]["block"] == "1" and blur[0]["client_ts"] == "1234.568"
    )
    js = c.get("/api/admin/export/events.json", headers=BEARER).json()
    assert any(e["client_ts"] == 1234.568 for e in js)

    # ---- include again, by the cookie (CSRF required) ---------------------------------------
    browser = new_client(app)
    csrf = login(browser)
    target = {"session_id": first, "reason": "the alarm was a test"}
    assert browser.post("/api/admin/participants/include", json=target).status_code == 403
    r = browser.post("/api/admin/participants/include", json=target,
                     headers={"X-CSRF-Token": csrf})  # fmt: skip
    assert r.status_code == 200 and r.json()["excluded"] is False
    assert r.json()["by"].startswith("admin-session:")
    analysis = c.get("/api/admin/analysis.json", headers=BEARER).json()
    assert [e for e in analysis["participants"]["excluded"] if e["rule"] == "manual"] == []
    log = csv_rows(c, "exclusions")
    assert [(x["action"], x["reason"]) for x in log] == [
        ("exclude", "reported a fire alarm"),
        ("include", "the alarm was a test"),
    ]
    with app.state.services.sessionmaker() as db:
        audit = [(a.action, a.target) for a in db.scalars(select(AuditRecord))]
        assert db.scalar(select(ManualExclusion.reason).order_by(ManualExclusion.id.desc()))
    assert ("exclude", f"session:{first}") in audit and ("include", f"session:{first}") in audit

    # ---- the dashboard form: errors shown beside it, never a raw JSON page -------------------
    r = browser.post("/admin/exclusions", follow_redirects=False,
                     data={"csrf_token": csrf, "action": "exclude", "session_id": "nope",
                           "reason": "typo"})  # fmt: skip
    assert r.status_code == 303 and "error=" in r.headers["location"]
    page_html = browser.get(r.headers["location"]).text
    assert "no session with id" in page_html and 'data-testid="exclusion-error"' in page_html
    r = browser.post("/admin/exclusions", follow_redirects=False,
                     data={"csrf_token": csrf, "action": "exclude", "session_id": second,
                           "reason": ""})  # fmt: skip
    assert "error=" in r.headers["location"]
    r = browser.post("/admin/exclusions", follow_redirects=False,
                     data={"csrf_token": csrf, "action": "exclude", "session_id": second,
                           "reason": "left the room"})  # fmt: skip
    assert "message=" in r.headers["location"]
    status = c.get("/api/admin/status.json", headers=BEARER).json()
    mine = next(s for s in status["sessions"] if s["session_id"] == second)
    assert mine["manual_exclusion"]["reason"] == "left the room"

    # ---- the dashboard's counts leave the pilot out unless asked ------------------------------
    assert status["pilot_sessions"] == 1
    assert status["totals"]["completed"] == 2
    assert sum(o["total"] for o in status["orders"]) == 3  # 2 completed + "blurry"
    counted = c.get("/api/admin/status.json", headers=BEARER, params={"include": "pilot"}).json()
    assert counted["totals"]["completed"] == 3
    assert next(s for s in status["sessions"] if s["session_id"] == pilot)["pilot"] is True

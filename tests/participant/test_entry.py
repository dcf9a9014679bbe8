"""Entry before consent (docs/api.md "Identity"), on SQLite and PostgreSQL: GET / stores nothing,
consent creates exactly one session (retried, double-clicked or concurrent), resume by
participant id, and the entry rate limit."""

from __future__ import annotations

import uuid
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from sqlalchemy import func, select

from server.db.models import (
    Assignment,
    Participant,
    ParticipantSession,
    Trial,
)
from tests.participant.conftest import Harness, config_text

ROW_TABLES = (Participant, ParticipantSession, Assignment, Trial)


def rows(h: Harness) -> dict[str, int]:
    with h.db() as db:
        return {
            m.__tablename__: int(db.scalar(select(func.count()).select_from(m))) for m in ROW_TABLES
        }


def test_entry_stores_nothing_before_consent(harness: Harness) -> None:
    empty = rows(harness)
    anonymous = harness.client()
    r = anonymous.get("/")
    assert r.status_code == 200 and "pl_entry" in r.cookies and "pl_session" not in r.cookies
    named = harness.client()
    assert named.get("/", params={"PROLIFIC_PID": "abc123", "STUDY_ID": "s"}).status_code == 200
    state = named.get("/api/session").json()
    assert state["status"] == "not_started" and state["consented"] is False
    assert state["session_id"] is None and state["trials"] == [] and state["pilot"] is False
    protocol = state["protocol"]
    assert protocol["consent_html"]
    assert protocol["device"] == {"min_width": 1000, "min_height": 600}
    # Every other participant call needs a session: none exists yet.
    event = {"client_id": str(uuid.uuid4()), "kind": "blur"}
    assert named.post("/api/events", json=event).status_code == 401
    assert named.post("/api/complete", json={}).status_code == 401
    # Declining (the page's "No") sends nothing; an abandoned entry leaves nothing behind.
    assert rows(harness) == empty == {t: 0 for t in empty}


def test_a_forged_entry_token_is_no_entry(harness: Harness) -> None:
    c = harness.client()
    c.cookies.set("pl_entry", "eyJleHRlcm5hbF9pZCI6ICJ4In0.forged.signature")
    assert c.get("/api/session").status_code == 401
    assert c.post("/api/consent", json={}).status_code == 401
    assert sum(rows(harness).values()) == 0


def test_consent_creates_one_session_however_often_it_is_sent(harness: Harness) -> None:
    c = harness.participant("double-clicker")
    entry_cookie = c.cookies["pl_entry"]
    first = c.post("/api/consent", json={})
    assert first.status_code == 200 and "pl_session" in first.cookies
    # The same entry token again (a retry whose answer was lost, a double click): same session,
    # same cookie.
    retry = harness.client()
    retry.cookies.set("pl_entry", entry_cookie)
    again = retry.post("/api/consent", json={})
    assert again.status_code == 200 and again.json() == first.json()
    assert again.cookies["pl_session"] == first.cookies["pl_session"]

    # Eight at once with that token.
    def consent(_: int) -> Any:
        other = harness.client()
        other.cookies.set("pl_entry", entry_cookie)
        return other.post("/api/consent", json={})

    with ThreadPoolExecutor(8) as pool:
        answers = list(pool.map(consent, range(8)))
    assert {a.status_code for a in answers} == {200}
    assert {a.cookies["pl_session"] for a in answers} == {first.cookies["pl_session"]}
    counts = rows(harness)
    assert counts["participants"] == counts["sessions"] == counts["assignments"] == 1
    with harness.db() as db:
        sess = db.scalars(select(ParticipantSession)).one()
        assert sess.consented_at is not None and sess.pilot is False
    state = c.get("/api/session").json()
    assert state["consented"] is True and state["status"] == "in_progress" and state["trials"]


def test_resume_by_participant_id_before_and_after_consent(harness: Harness) -> None:
    # Two browsers open the same id before either consents: the second consent resumes the
    # first's session (one session for one id).
    a = harness.participant("twice")
    b = harness.participant("twice")
    assert a.post("/api/consent", json={}).status_code == 200
    session_a = a.get("/api/session").json()["session_id"]
    assert b.post("/api/consent", json={}).status_code == 200
    assert b.get("/api/session").json()["session_id"] == session_a
    assert a.get("/api/session").status_code == 401  # the newer browser holds the session
    # A returning participant id resumes its session at GET / (the session cookie, no entry).
    c = harness.client()
    r = c.get("/", params={"participant": "twice"})
    assert "pl_session" in r.cookies and "pl_entry" not in r.cookies
    assert c.get("/api/session").json()["session_id"] == session_a
    assert rows(harness)["sessions"] == 1


def test_a_session_counts_for_balance_only_once_consented(make_harness: Any) -> None:
    h = make_harness(config_text(order_balance='"all"'))
    for i in range(10):
        h.participant(f"left-{i}")  # entered, never consented
    for i in range(6):
        assert h.participant(f"in-{i}").post("/api/consent", json={}).status_code == 200
    with h.db() as db:
        orders = Counter(a.order_index for a in db.scalars(select(Assignment)))
    assert orders == Counter(range(6))


def test_entry_is_rate_limited_per_address(make_harness: Any) -> None:
    h = make_harness(entry_rate="3/minute")
    c = h.client()
    for _ in range(3):
        assert c.get("/").status_code == 200
    r = c.get("/")
    assert r.status_code == 429
    assert int(r.headers["retry-after"]) >= 1
    assert "text/html" in r.headers["content-type"] and "tries again by itself" in r.text
    assert 'http-equiv="refresh"' in r.text
    # Consents that create a session are counted too.
    h2 = make_harness(entry_rate="2/minute")
    tokens = []
    for _ in range(2):
        other = h2.client()
        other.get("/")
        tokens.append(other.cookies["pl_entry"])
    for token, expected in zip(tokens, (200, 200), strict=True):
        x = h2.client()
        x.cookies.set("pl_entry", token)
        assert x.post("/api/consent", json={}).status_code == expected
    third = h2.client()
    third.cookies.set("pl_entry", tokens[0])
    refused = third.post("/api/consent", json={})
    assert refused.status_code == 429 and int(refused.headers["retry-after"]) >= 1
    assert rows(h2)["sessions"] == 2

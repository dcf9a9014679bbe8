"""Pilot runs, the participant's side (docs/study.md "Pilot runs"), on SQLite and PostgreSQL:
signed expiring links, the session marked pilot, out of the balance, completion with skipped
mazes for pilots only."""

from __future__ import annotations

import time
from collections import Counter
from typing import Any
from urllib.parse import parse_qs, urlsplit

import pytest
from sqlalchemy import select

from server.db.models import Assignment, ParticipantSession
from tests.participant.conftest import Harness, config_text, final_body, new_id

TOKEN = "pilot-test-admin-token-0123456789abcdef"
BEARER = {"Authorization": f"Bearer {TOKEN}"}


def pilot_url(h: Harness) -> str:
    r = h.client().post("/api/admin/pilot-links", headers=BEARER)
    assert r.status_code == 200, r.text
    assert list(r.json()) == ["url"]
    return str(r.json()["url"])


def enter(h: Harness, url: str) -> Any:
    c = h.client()
    response = c.get(url)
    return c, response


@pytest.fixture
def h(make_harness: Any) -> Harness:
    return make_harness(config_text(order_balance='"all"'), admin_token=TOKEN)


def test_pilot_link_shape_and_its_session_is_marked(h: Harness) -> None:
    url = pilot_url(h)
    parts = urlsplit(url)
    query = parse_qs(parts.query)
    assert parts.path == "/" and query["participant"][0].startswith("pilot-")
    assert query["pilot"][0]
    assert h.client().post("/api/admin/pilot-links").status_code == 401  # admin only
    c, page = enter(h, url)
    assert page.status_code == 200
    assert c.get("/api/session").json()["pilot"] is True
    assert c.post("/api/consent", json={}).status_code == 200
    assert c.get("/api/session").json()["pilot"] is True
    with h.db() as db:
        assert db.scalars(select(ParticipantSession)).one().pilot is True
    # A plain link is no pilot.
    plain = h.participant("real-1")
    assert plain.post("/api/consent", json={}).status_code == 200
    assert plain.get("/api/session").json()["pilot"] is False


def test_forged_and_foreign_pilot_tokens_are_refused(h: Harness) -> None:
    url = pilot_url(h)
    query = parse_qs(urlsplit(url).query)
    participant, token = query["participant"][0], query["pilot"][0]
    forged = token[:-2] + ("AA" if token[-2:] != "AA" else "BB")
    for bad in (
        f"/?participant={participant}&pilot={forged}",
        f"/?participant=someone-else&pilot={token}",  # a token names its own participant id
        f"/?participant={participant}&pilot=not-a-token",
        f"/?pilot={token}",
    ):
        c, page = enter(h, bad)
        assert page.status_code == 403 and "pilot link is not valid" in page.text, bad
        assert "pl_entry" not in page.cookies
    with h.db() as db:
        assert db.scalars(select(ParticipantSession)).all() == []


def test_an_expired_pilot_link_is_refused(h: Harness, monkeypatch: pytest.MonkeyPatch) -> None:
    days = h.app.state.services.settings.pilot_link_days
    real = time.time
    monkeypatch.setattr(time, "time", lambda: real() - days * 86400 - 60)
    old = pilot_url(h)  # signed a little more than pilot_link_days ago
    monkeypatch.setattr(time, "time", real)
    c, page = enter(h, old)
    assert page.status_code == 403 and "expired" in page.text
    fresh = pilot_url(h)
    assert enter(h, fresh)[1].status_code == 200


def test_pilots_do_not_count_for_balance(h: Harness) -> None:
    for _ in range(4):
        c, _page = enter(h, pilot_url(h))
        assert c.post("/api/consent", json={}).status_code == 200
    for i in range(6):
        assert h.participant(f"real-{i}").post("/api/consent", json={}).status_code == 200
    with h.db() as db:
        real = Counter(
            a.order_index
            for a in db.scalars(
                select(Assignment)
                .join(ParticipantSession, ParticipantSession.id == Assignment.session_id)
                .where(ParticipantSession.pilot.is_(False))
            )
        )
    assert real == Counter(range(6))  # each of the 6 orders once, as if no pilot had run


def finish_without_predictions(c: Any) -> Any:
    state = c.get("/api/session").json()
    for block in range(1, 4):
        r = c.post(
            "/api/questionnaire",
            json={"client_id": new_id(), "block": block, "anticipation": 4, "logic": 4,
                  "surprise": 4},
        )  # fmt: skip
        assert r.status_code == 200, r.text
    assert (
        c.post("/api/final", json=final_body(state["protocol"]["robot_colors"])).status_code == 200
    )
    return c.post("/api/complete", json={})


def test_complete_accepts_skipped_mazes_for_pilots_only(h: Harness) -> None:
    c, _page = enter(h, pilot_url(h))
    assert c.post("/api/consent", json={}).status_code == 200
    done = finish_without_predictions(c)
    assert done.status_code == 200 and done.json()["completion_code"]
    real = h.participant("real-skipper")
    assert real.post("/api/consent", json={}).status_code == 200
    refused = finish_without_predictions(real)
    assert refused.status_code == 409 and refused.json()["missing"]["steps"]

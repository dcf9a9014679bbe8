"""No cross-participant access: B's cookie never reads or changes A's rows (hypothesis).

Identity is the `pl_session` cookie alone (docs/api.md). The attacker holds a valid cookie of its
own and knows everything about the victim that travels in the victim's requests: its session id,
its client ids, its payloads. Whatever it sends, the victim's rows stay byte for byte the same and
nothing of the victim comes back.
"""

from __future__ import annotations

import copy
import sqlite3
import uuid
from dataclasses import dataclass, field
from typing import Any

import pytest
from fastapi import FastAPI
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.security.conftest import TestClient, participant, prediction_body

TABLES = {
    "predictions": "session_id",
    "page_events": "session_id",
    "questionnaire_responses": "session_id",
    "final_questionnaires": "session_id",
    "trajectories": "session_id",
    "assignments": "session_id",
    "sessions": "id",
}


@dataclass
class Person:
    client: TestClient
    state: dict[str, Any]
    session_pk: int = 0
    payloads: dict[str, dict[str, Any]] = field(default_factory=dict)
    acks: dict[str, Any] = field(default_factory=dict)

    @property
    def session_id(self) -> str:
        return str(self.state["session_id"])


def db(app: FastAPI) -> sqlite3.Connection:
    return sqlite3.connect(app.state.services.engine.url.database)


def snapshot(app: FastAPI, session_pk: int) -> dict[str, list[tuple[Any, ...]]]:
    conn = db(app)
    try:
        return {
            table: conn.execute(
                f"SELECT * FROM {table} WHERE {column} = ? ORDER BY 1", (session_pk,)
            ).fetchall()
            for table, column in TABLES.items()
        }
    finally:
        conn.close()


def make_person(app: FastAPI, writes: bool) -> Person:
    client = participant(app, f"iso-{uuid.uuid4().hex[:8]}")
    assert client.post("/api/consent", json={}).status_code == 200
    person = Person(client, client.get("/api/session").json())
    conn = db(app)
    person.session_pk = conn.execute(
        "SELECT id FROM sessions WHERE public_id = ?", (person.session_id,)
    ).fetchone()[0]
    conn.close()
    if writes:
        trial = person.state["trials"][0]
        bodies = {
            "/api/predictions": prediction_body(trial, 0),
            "/api/events": {"client_id": str(uuid.uuid4()), "kind": "blur", "detail": "victim"},
        }
        for path, body in bodies.items():
            response = client.post(path, json=body)
            assert response.status_code == 200, response.text
            person.payloads[path] = body
            person.acks[path] = response.json()
        person.state = client.get("/api/session").json()
    return person


@pytest.fixture(scope="module")
def people(app: FastAPI) -> list[Person]:
    return [make_person(app, writes=True) for _ in range(2)] + [make_person(app, writes=False)]


def attacks(victim: Person, attacker: Person) -> list[tuple[str, str, Any, dict[str, Any]]]:
    """(method, path, json body, query params) the attacker may try with its own cookie."""
    out: list[tuple[str, str, Any, dict[str, Any]]] = []
    sid = {"session_id": victim.session_id}
    out.append(("GET", "/api/session", None, sid))
    out.append(("GET", "/api/session", None, {"participant": "x", **sid}))
    for path, body in victim.payloads.items():
        out.append(("POST", path, copy.deepcopy(body), {}))  # replay: same client_id
        out.append(("POST", path, {**copy.deepcopy(body), **sid}, {}))  # smuggled id: 422
        fresh = {**copy.deepcopy(body), "client_id": str(uuid.uuid4())}
        out.append(("POST", path, fresh, sid))  # same natural key, new id
    for trial in victim.state["trials"]:
        for step in range(min(2, trial["steps"])):
            out.append(("POST", "/api/predictions", prediction_body(trial, step), sid))
    colors = victim.state["protocol"].get("robot_colors") or list(
        victim.state["protocol"]["colors"]
    )
    out.append(("POST", "/api/questionnaire",
                {"client_id": str(uuid.uuid4()), "block": 1, "anticipation": 1, "logic": 1,
                 "surprise": 1}, sid))  # fmt: skip
    out.append(("POST", "/api/final",
                {"client_id": str(uuid.uuid4()), "age": 40, "age_declined": False,
                 "gender": "female", "rank_anticipation": colors[:3], "rank_logic": colors[:3]},
                sid))  # fmt: skip
    out.append(("POST", "/api/complete", {}, sid))
    out.append(("POST", "/api/consent", {}, sid))
    return out


@settings(
    max_examples=120,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(data=st.data())
def test_a_cookie_never_reaches_another_participant(
    app: FastAPI, people: list[Person], data: st.DataObject
) -> None:
    victim_index = data.draw(st.sampled_from([0, 1]), label="victim")
    attacker_index = data.draw(
        st.sampled_from([i for i in range(len(people)) if i != victim_index]), label="attacker"
    )
    victim, attacker = people[victim_index], people[attacker_index]
    method, path, body, params = data.draw(st.sampled_from(attacks(victim, attacker)), label="call")

    before = snapshot(app, victim.session_pk)
    response = attacker.client.request(method, path, json=body, params=params)
    after = snapshot(app, victim.session_pk)

    assert after == before, f"{method} {path} by another participant changed the victim's rows"
    assert response.status_code < 500, response.text
    text = response.text
    assert victim.session_id not in text
    for ack in victim.acks.values():
        assert ack["received_at"] not in text, "the victim's acknowledgement was disclosed"
    if path == "/api/session":
        assert response.json()["session_id"] == attacker.session_id


def test_without_a_cookie_every_participant_call_is_401(app: FastAPI, people: list[Person]) -> None:
    anonymous = TestClient(app)
    victim = people[0]
    for method, path, body, params in attacks(victim, people[2]):
        response = anonymous.request(method, path, json=body, params=params)
        assert response.status_code in (401, 422), (method, path, response.status_code)


def test_a_forged_cookie_is_401(app: FastAPI, people: list[Person]) -> None:
    forged = TestClient(app, cookies={"pl_session": people[0].session_id})
    assert forged.get("/api/session").status_code == 401

"""NUL and unpaired surrogates in free text: a 422 naming the field on SQLite and on PostgreSQL
alike (PostgreSQL cannot store a NUL; neither can store a lone surrogate), the participant can
then send the clean answer, and no log line carries a participant's answers (issue 11, item 2)."""

from __future__ import annotations

import json
import logging
import uuid
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # starlette's TestClient wants httpx2; nothing of ours
    from fastapi.testclient import TestClient

from server.app import create_app
from tests.security.conftest import make_settings

SECRET = f"answer-{uuid.uuid4().hex}"


@pytest.fixture
def client(tmp_path: Path, database_url: str) -> Iterator[TestClient]:
    app = create_app(make_settings(tmp_path, database_url=database_url))
    with TestClient(app, raise_server_exceptions=False) as main:
        main.get("/", params={"participant": f"nul-{uuid.uuid4().hex[:8]}"})
        assert main.post("/api/consent", json={}).status_code == 200
        yield main


def final_body(client: TestClient, **fields: Any) -> dict[str, Any]:
    colors = sorted({t["robot_color"] for t in client.get("/api/session").json()["trials"]
                     if t["block"] > 0})  # fmt: skip
    body = {
        "client_id": str(uuid.uuid4()),
        "age": 87,
        "age_declined": False,
        "gender": "self_describe",
        "gender_self_description": f"self {SECRET}",
        "rank_anticipation": colors,
        "rank_logic": colors,
        "comments": f"comment {SECRET}",
    }
    body.update(fields)
    return body


def post_raw(client: TestClient, path: str, body: dict[str, Any], raw_value: str) -> Any:
    """POST `body` whose one string value "@@" is replaced by `raw_value` as raw JSON text (a lone
    surrogate escape cannot be built as a Python str that json.dumps would keep)."""
    text = json.dumps(body).replace('"@@"', f'"{raw_value}"')
    return client.post(path, content=text, headers={"content-type": "application/json"})


def assert_refused(response: Any, field: str, why: str = "cannot be stored") -> None:
    assert response.status_code == 422, response.text
    assert response.json()["message"].startswith(f"{field}: "), response.json()
    assert why in response.json()["message"]


@pytest.mark.parametrize("field", ["comments", "gender_self_description"])
@pytest.mark.parametrize("bad", ["nul", "surrogate"])
def test_final_free_text_refused_then_clean_answer_stored(
    client: TestClient, field: str, bad: str, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG)
    body = final_body(client)
    if bad == "nul":
        response = client.post("/api/final", json={**body, field: f"x\u0000 {SECRET}"})
        assert_refused(response, field)
    else:  # the JSON parser itself refuses it (no str can be made of it)
        response = post_raw(client, "/api/final", {**body, field: "@@"}, f"\\ud800 {SECRET}")
        assert_refused(response, field, why="")
    # The participant is not stuck: the retry without the character is stored.
    assert client.post("/api/final", json=final_body(client)).status_code == 200
    logged = "\n".join(caplog.text.splitlines() + [r.getMessage() for r in caplog.records])
    assert SECRET not in logged


def test_event_detail_and_ranking_refused(client: TestClient) -> None:
    event = {"client_id": str(uuid.uuid4()), "kind": "blur", "detail": "tab\u0000"}
    assert_refused(client.post("/api/events", json=event), "detail")
    assert client.post("/api/events", json={**event, "detail": "tab"}).status_code == 200
    body = final_body(client)
    ranking = [body["rank_logic"][0] + "\u0000", *body["rank_logic"][1:]]
    assert_refused(client.post("/api/final", json={**body, "rank_logic": ranking}), "rank_logic.0")


def test_gender_refused(client: TestClient) -> None:
    response = client.post("/api/final", json=final_body(client, gender="male\u0000"))
    assert_refused(response, "gender")

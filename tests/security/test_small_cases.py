"""The smaller cases of issue 11, item 9: a config that is not UTF-8 and a bad maze no phase uses
stop the start; a prediction that is not JSON is refused like every other body; a key given twice
is refused; HEAD is answered as GET without a body."""

from __future__ import annotations

import json
import uuid
import warnings
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError
from sqlalchemy import func, select

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # starlette's TestClient wants httpx2; nothing of ours
    from fastapi.testclient import TestClient

from server.db.models import PageEvent, Prediction
from server.jsonbody import refuse_repeated_keys
from server.study.config import ConfigError, load_config
from tests.security.conftest import BEARER, SHORT, participant, prediction_body

JSON = {"content-type": "application/json"}


def test_a_config_that_is_not_utf8_is_refused_with_its_line(tmp_path: Path) -> None:
    text = SHORT.read_bytes()
    line = text[: text.index(b'title = "')].count(b"\n") + 1
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(text.replace(b'title = "Predict', b'title = "Pr\xe9dict', 1))
    with pytest.raises(ConfigError, match=rf"line {line}, column 12: not UTF-8 \(byte 0xe9\)"):
        load_config(bad)


def test_a_bad_maze_that_no_phase_uses_is_refused(tmp_path: Path) -> None:
    unused = '\n[mazes.Later]\ntest_phase = false\nlayout = """\n#####\n#S?G#\n#####\n"""\n'
    config = tmp_path / "unused.toml"
    config.write_text(SHORT.read_text(encoding="utf-8") + unused, encoding="utf-8")
    with pytest.raises(ConfigError) as refused:
        load_config(config)
    assert refused.value.key == "mazes.Later"
    assert "?" in refused.value.message


def count(app: FastAPI, model: Any) -> int:
    with app.state.services.sessionmaker() as db:
        return int(db.scalar(select(func.count()).select_from(model)))


@pytest.fixture
def client(app: FastAPI) -> TestClient:
    c = participant(app)
    assert c.post("/api/consent", json={}).status_code == 200
    return c


def test_a_prediction_that_is_not_json_is_refused_like_every_body(
    app: FastAPI, client: TestClient
) -> None:
    trial = client.get("/api/session").json()["trials"][0]
    before = count(app, Prediction)
    text = json.dumps(prediction_body(trial, 0))
    event = json.dumps({"client_id": str(uuid.uuid4()), "kind": "blur"})
    for content_type in ("text/plain", "application/x-www-form-urlencoded", None):
        headers = {"content-type": content_type} if content_type else {}
        refused = client.post("/api/predictions", content=text, headers=headers)
        other = client.post("/api/events", content=event, headers=headers)
        assert refused.status_code == other.status_code == 422, (content_type, refused.text)
        assert refused.json() == other.json()
    assert count(app, Prediction) == before
    assert client.post("/api/predictions", content=text, headers=JSON).status_code == 200


def repeat_key(body: dict[str, Any], key: str, first: Any) -> str:
    """`body` as JSON text with `key` given twice: `first`, then its value in `body`."""
    rest = json.dumps(body)[1:]
    return "{" + f"{json.dumps(key)}: {json.dumps(first)}, " + rest


def test_a_key_given_twice_is_refused(app: FastAPI, client: TestClient) -> None:
    trial = client.get("/api/session").json()["trials"][0]
    predictions, events = count(app, Prediction), count(app, PageEvent)
    cases = [
        ("/api/predictions", repeat_key(prediction_body(trial, 0), "key", "down")),
        ("/api/events", repeat_key({"client_id": str(uuid.uuid4()), "kind": "blur"}, "kind", "x")),
        ("/api/consent", '{"a": 1, "a": 2}'),
    ]
    for path, text in cases:
        refused = client.post(path, content=text, headers=JSON)
        assert refused.status_code == 422, (path, refused.text)
        assert "given twice" in refused.json()["message"], refused.json()
    assert (count(app, Prediction), count(app, PageEvent)) == (predictions, events)
    admin = client.post(
        "/api/admin/participants/withdraw",
        content='{"participant_id": "a", "participant_id": "b"}',
        headers={**JSON, **BEARER},
    )
    assert admin.status_code == 422 and "given twice" in admin.json()["message"]


def test_the_prediction_routes_key_check() -> None:
    """refuse_repeated_keys counts colons as an upper bound on keys: one inside a string sends
    the body to the full check, which accepts it; a repeated key is refused whatever the count."""
    refuse_repeated_keys(b'{"a": "x:y", "b": 1}', 2)
    with pytest.raises(RequestValidationError):
        refuse_repeated_keys(b'{"a": 1, "a": 2}', 1)
    with pytest.raises(RequestValidationError):
        refuse_repeated_keys(b'{"a": {"b": 1, "b": 2}}', 1)


def test_head_is_answered_as_get_without_a_body(app: FastAPI) -> None:
    anonymous = TestClient(app)
    head = anonymous.head("/", params={"participant": f"head-{uuid.uuid4().hex[:8]}"})
    assert head.status_code == 200
    assert head.content == b""
    assert head.headers["content-type"].startswith("text/html")
    get = TestClient(app).get("/", params={"participant": f"head-{uuid.uuid4().hex[:8]}"})
    assert int(head.headers["content-length"]) == len(get.content)
    assert anonymous.head("/livez").status_code == 200
    assert anonymous.head("/nowhere").status_code == 404

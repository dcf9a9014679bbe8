"""A body over 64 KiB gets 413 on every write, declared or chunked, and nothing is stored."""

from __future__ import annotations

import json
import socket
import sqlite3
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi import FastAPI

from server.middleware import MAX_BODY_BYTES
from tests.faults import harness
from tests.security.conftest import participant, prediction_body

WRITES = ["/api/consent", "/api/predictions", "/api/events", "/api/questionnaire",
          "/api/final", "/api/complete"]  # fmt: skip
TABLES = ["predictions", "page_events", "questionnaire_responses", "final_questionnaires",
          "submission_conflicts"]  # fmt: skip


def counts(app: FastAPI) -> dict[str, int]:
    path = app.state.services.engine.url.database
    conn = sqlite3.connect(path)
    try:
        return {t: conn.execute(f"SELECT count(*) FROM {t}").fetchone()[0] for t in TABLES}
    finally:
        conn.close()


def oversized_prediction(trial: dict, step: int) -> dict:  # type: ignore[type-arg]
    # A valid prediction but for a padding field: too big, whatever else is wrong with it.
    return prediction_body(trial, step, padding="p" * (MAX_BODY_BYTES + 10))


@pytest.mark.parametrize("path", WRITES)
def test_declared_oversized_body_gets_413(app: FastAPI, path: str) -> None:
    client = participant(app)
    trial = client.get("/api/session").json()["trials"][0]
    before = counts(app)
    response = client.post(path, json=oversized_prediction(trial, 0))
    assert response.status_code == 413
    assert counts(app) == before


def test_body_just_under_the_limit_reaches_validation(app: FastAPI) -> None:
    client = participant(app)
    trial = client.get("/api/session").json()["trials"][0]
    body = prediction_body(trial, 0, padding="")
    raw = json.dumps(body)
    body["padding"] = "p" * (MAX_BODY_BYTES - len(raw) - 1)
    response = client.post("/api/predictions", content=json.dumps(body))
    assert len(json.dumps(body)) <= MAX_BODY_BYTES
    assert response.status_code == 422  # extra="forbid": refused by the schema, not the limit


def chunked_request(port: int, cookie: str, body: bytes, chunk: int = 4096) -> int:
    """A raw HTTP/1.1 POST with Transfer-Encoding: chunked and no Content-Length."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        head = (
            f"POST /api/predictions HTTP/1.1\r\nHost: 127.0.0.1\r\nCookie: pl_session={cookie}\r\n"
            "Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n"
        )
        sock.sendall(head.encode())
        try:
            for i in range(0, len(body), chunk):
                part = body[i : i + chunk]
                sock.sendall(f"{len(part):x}\r\n".encode() + part + b"\r\n")
            sock.sendall(b"0\r\n\r\n")
        except (BrokenPipeError, ConnectionResetError):
            pass  # the server may answer 413 and close before the upload ends
        status_line = sock.makefile("rb").readline()
    return int(status_line.split()[1])


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[harness.LiveServer]:
    with harness.LiveServer(tmp_path_factory.mktemp("body-limit")) as server:
        yield server


def test_chunked_upload_over_the_limit_on_real_uvicorn(live: harness.LiveServer) -> None:
    import httpx

    entry = httpx.get(live.url + "/", params={"participant": "chunked-1"})
    consent = httpx.post(live.url + "/api/consent", json={}, cookies=entry.cookies)
    assert consent.status_code == 200  # consent creates the session and its cookie
    cookie = consent.cookies["pl_session"]
    jar = {"pl_session": cookie}
    state = httpx.get(live.url + "/api/session", cookies=jar).json()
    trial = state["trials"][0]
    big = json.dumps(oversized_prediction(trial, 0)).encode()
    small = json.dumps(prediction_body(trial, 0)).encode()

    assert chunked_request(live.port, cookie, big) == 413
    conn = sqlite3.connect(Path(live.sqlite_path))
    assert conn.execute("SELECT count(*) FROM predictions").fetchone()[0] == 0
    # The same request under the limit, chunked too, is stored: the limit is what refused it.
    assert chunked_request(live.port, cookie, small) == 200
    assert conn.execute("SELECT count(*) FROM predictions").fetchone()[0] == 1
    conn.close()

"""Fixtures of the security tests: the real app (debug off) on a temporary SQLite database."""

from __future__ import annotations

import uuid
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI

with warnings.catch_warnings():
    # starlette warns at import that its TestClient wants httpx2; it says nothing about our code.
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import ROOT, Settings

SHORT = ROOT / "study_configs" / "short.toml"
ADMIN_PASSWORD = "security-test-password-5f1c2a"
ADMIN_TOKEN = "security-test-token-9b7e3d0c11"
BEARER = {"Authorization": f"Bearer {ADMIN_TOKEN}"}


def make_settings(data_dir: Path, **overrides: Any) -> Settings:
    values: dict[str, Any] = {
        "data_dir": data_dir,
        "database_url": f"sqlite:///{data_dir / 'security.sqlite3'}",
        "study_config": SHORT,
        "admin_password": ADMIN_PASSWORD,
        "admin_token": ADMIN_TOKEN,
        "secret_key": "security-test-secret-" + "s" * 40,
        "debug": False,
        "entry_rate": "100000/minute",  # every test client is the same address
    }
    values.update(overrides)
    return Settings(**values)


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FastAPI]:
    """One production-like app (debug off) per test module; its lifespan runs once."""
    application = create_app(make_settings(tmp_path_factory.mktemp("security")))
    with TestClient(application):
        yield application


def browser(app: FastAPI) -> TestClient:
    """A new client with its own cookie jar, on an app whose lifespan already ran."""
    return TestClient(app)


def participant(app: FastAPI, external_id: str | None = None) -> TestClient:
    client = browser(app)
    response = client.get("/", params={"participant": external_id or f"sec-{uuid.uuid4().hex[:8]}"})
    assert response.status_code == 200, response.text
    # No session before consent (the entry token only); consent creates it and its cookie.
    assert client.post("/api/consent", json={}).status_code == 200
    assert client.cookies.get("pl_session")
    return client


def prediction_body(trial: dict[str, Any], step: int, **extra: Any) -> dict[str, Any]:
    body = {
        "client_id": str(uuid.uuid4()),
        "block": trial["block"],
        "maze_position": trial["maze_position"],
        "step": step,
        "key": "up",
        "rt_ms": 432.5,
        "onset_ts": 1000.0,
        "key_ts": 1432.5,
        "time_origin": 1.765e12,
        "early_presses": 0,
    }
    body.update(extra)
    return body

"""Fixtures of the admin tests: an app on a temporary SQLite database with known admin secrets."""

from __future__ import annotations

import re
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI

with warnings.catch_warnings():
    # starlette warns at import that its TestClient wants httpx2; the suite's filters make
    # warnings errors, and this one says nothing about our code.
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import ROOT, Settings
from tests.conftest import free_port

SHORT = ROOT / "study_configs" / "short.toml"
ADMIN_PASSWORD = "admin-test-password-3c9e"
ADMIN_TOKEN = "admin-test-token-8d21f0a"
BEARER = {"Authorization": f"Bearer {ADMIN_TOKEN}"}


def make_settings(tmp_path: Path, config: Path = SHORT, **kw: Any) -> Settings:
    base: dict[str, Any] = {
        "data_dir": tmp_path / "data",
        "database_url": f"sqlite:///{tmp_path / 'admin.sqlite3'}",
        "study_config": config,
        "admin_password": ADMIN_PASSWORD,
        "admin_token": ADMIN_TOKEN,
        "debug": True,
        "entry_rate": "100000/minute",  # every test client is the same address
    }
    base.update(kw)
    return Settings(**base)


@pytest.fixture
def admin_app(tmp_path: Path) -> FastAPI:
    return create_app(make_settings(tmp_path))


@pytest.fixture
def client(admin_app: FastAPI) -> Iterator[TestClient]:
    with TestClient(admin_app) as c:
        yield c


def new_client(app: FastAPI) -> TestClient:
    """Another browser (own cookie jar) on an app whose lifespan already ran."""
    return TestClient(app)


def login(c: TestClient, password: str = ADMIN_PASSWORD) -> str:
    """Log in through the form; returns the session's CSRF token (read from the dashboard)."""
    page = c.get("/admin/login")
    token = re.search(r'name="login_token" value="([^"]+)"', page.text)
    assert token, page.text
    r = c.post(
        "/admin/login",
        data={"password": password, "login_token": token.group(1)},
        follow_redirects=False,
    )
    assert r.status_code == 303, r.text
    dash = c.get("/admin")
    assert dash.status_code == 200, dash.text
    csrf = re.search(r'name="csrf_token" value="([^"]+)"', dash.text)
    assert csrf
    return csrf.group(1)


class ThreadServer:
    """uvicorn serving an app in a thread, on 127.0.0.1:<free port>."""

    def __init__(self, app: FastAPI) -> None:
        import uvicorn

        self.port = free_port()
        self.base_url = f"http://127.0.0.1:{self.port}"
        config = uvicorn.Config(
            app, host="127.0.0.1", port=self.port, log_level="warning", lifespan="on"
        )
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> ThreadServer:
        self.thread.start()
        deadline = time.monotonic() + 120
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.05)
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=30)


@pytest.fixture
def live_app(tmp_path: Path) -> Callable[..., ThreadServer]:
    """A factory: live_app(config=...) -> a started ThreadServer (stopped by the caller)."""

    def make(config: Path = SHORT, **kw: Any) -> ThreadServer:
        return ThreadServer(create_app(make_settings(tmp_path, config, **kw)))

    return make

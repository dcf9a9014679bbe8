"""Fixtures of the admin tests: an app on a temporary SQLite database with known admin secrets."""

from __future__ import annotations

import re
import sqlite3
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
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


# ---- one live study and one Chromium per browser-test module ------------------------------------


@dataclass
class LiveStudy:
    """A started server on its own SQLite file, with simulated participants already through."""

    server: ThreadServer
    db_path: Path
    report: Any  # server.simulate.SimulationReport

    @property
    def base_url(self) -> str:
        return self.server.base_url

    def query(self, sql: str, params: tuple[Any, ...] = ()) -> list[sqlite3.Row]:
        conn = sqlite3.connect(self.db_path, timeout=10)
        conn.row_factory = sqlite3.Row
        try:
            return list(conn.execute(sql, params))
        finally:
            conn.close()


TARGET = 10  # the module study's study.max_participants


@pytest.fixture(scope="module")
def live_study(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveStudy]:
    """short.toml with a recruitment target, 5 simulated participants (the paper's model
    observer). Simulated before any browser starts: sync Playwright holds the event loop."""
    from server import simulate

    tmp = tmp_path_factory.mktemp("live-study")
    config = tmp / "short-target.toml"
    text = SHORT.read_text(encoding="utf-8")
    config.write_text(
        text.replace('id = "short-v1"', f'id = "short-target-v1"\nmax_participants = {TARGET}'),
        encoding="utf-8",
    )
    with ThreadServer(create_app(make_settings(tmp, config))) as server:
        report = simulate.run(server.base_url, 5, observer="model", seed=3, timeout_s=300)
        assert report.completed == 5, [p.error for p in report.participants if not p.ok][:3]
        yield LiveStudy(server, tmp / "admin.sqlite3", report)


@pytest.fixture(scope="module")
def admin_browser(
    live_study: LiveStudy, chromium_path: str, chromium_args: list[str]
) -> Iterator[Any]:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:  # pragma: no cover - dev dependency
        pytest.skip(f"chromium unavailable: playwright not installed ({exc})")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium_path, args=chromium_args)
        try:
            yield browser
        finally:
            browser.close()


@pytest.fixture
def admin_page(admin_browser: Any, live_study: LiveStudy) -> Iterator[Any]:
    """A logged-in page at 1280 x 900 whose uncaught errors, CSP refusals and failed requests
    (the favicon probe aside) are collected in page.problems."""
    context = admin_browser.new_context(
        viewport={"width": 1280, "height": 900}, accept_downloads=True
    )
    context.set_default_timeout(15_000)
    page = context.new_page()
    problems: list[str] = []
    page.on("pageerror", lambda e: problems.append(str(e)))
    page.on(
        "console",
        lambda m: (
            problems.append(m.text)
            if m.type == "error" and "Content Security Policy" in m.text
            else None
        ),
    )
    page.on(
        "response",
        lambda r: (
            problems.append(f"{r.status} {r.url}")
            if r.status >= 400
            and not r.url.endswith("/favicon.ico")
            and r.request.resource_type != "document"
            else None
        ),
    )
    page.problems = problems
    page.goto(f"{live_study.base_url}/admin/login")
    page.fill("[data-testid=admin-password]", ADMIN_PASSWORD)
    page.click("[data-testid=admin-login]")
    page.wait_for_url(f"{live_study.base_url}/admin")
    try:
        yield page
    finally:
        context.close()

"""Browser fixtures: a real uvicorn server per study config, headless Chromium through Playwright.

The server runs as a subprocess (`python -m server`) on a free port and its own SQLite file, so
the tests see exactly what a participant's browser sees; the database file is read directly to
check what was stored. Chromium is Debian's (`chromium_path` in tests/conftest.py): a missing
browser skips here and fails under CI=true (hook in tests/conftest.py).
"""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import free_port

ROOT = Path(__file__).resolve().parents[2]
SHORT_CONFIG = ROOT / "study_configs" / "short.toml"
PAPER_CONFIG = ROOT / "study_configs" / "paper.toml"
STARTUP_TIMEOUT_S = 300.0  # the paper config precomputes every policy at startup


@dataclass
class LiveServer:
    """A running `python -m server` and the SQLite file it writes."""

    base_url: str
    db_path: Path
    log_path: Path
    process: subprocess.Popen[bytes]

    def db(self) -> sqlite3.Connection:
        conn = sqlite3.connect(self.db_path, timeout=10)
        conn.row_factory = sqlite3.Row
        return conn

    def query(self, sql: str, params: tuple[Any, ...] = ()) -> list[sqlite3.Row]:
        conn = self.db()
        try:
            return list(conn.execute(sql, params))
        finally:
            conn.close()

    def session_pk(self, external_id: str) -> int:
        rows = self.query(
            "SELECT s.id FROM sessions s JOIN participants p ON p.id = s.participant_id"
            " WHERE p.external_id = ? ORDER BY s.id",
            (external_id,),
        )
        assert len(rows) == 1, f"expected one session for {external_id}, got {len(rows)}"
        return int(rows[0]["id"])

    def log_tail(self, n: int = 60) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""


def _wait_until_answering(server: LiveServer) -> None:
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while time.monotonic() < deadline:
        if server.process.poll() is not None:
            pytest.fail(f"server exited with {server.process.returncode}:\n{server.log_tail()}")
        try:
            # No cookie: the contract says 401; any HTTP answer means the app is up.
            urllib.request.urlopen(server.base_url + "/api/session", timeout=2)
            return
        except urllib.error.HTTPError:
            return
        except (urllib.error.URLError, ConnectionError, TimeoutError, OSError):
            time.sleep(0.2)
    pytest.fail(f"server did not answer within {STARTUP_TIMEOUT_S} s:\n{server.log_tail()}")


def start_server(config: Path, workdir: Path) -> LiveServer:
    if not config.exists():
        pytest.fail(f"study config {config} is missing")
    port = free_port()
    db_path = workdir / "db.sqlite"
    log_path = workdir / "server.log"
    env = {
        **os.environ,
        "APP_DATABASE_URL": f"sqlite:///{db_path}",
        "APP_STUDY_CONFIG": str(config),
        "APP_DATA_DIR": str(workdir / "data"),
        "APP_ADMIN_PASSWORD": "browser-test-admin-password-7f3a",
        "APP_ADMIN_TOKEN": "browser-test-admin-token-91c2d",
        "APP_SECRET_KEY": "browser-test-secret-key-5b8e0c1d2f",
        "APP_DEBUG": "1",
        "APP_ENTRY_RATE": "100000/minute",  # every test's browser comes from 127.0.0.1
    }
    log = open(log_path, "wb")  # noqa: SIM115 - lives as long as the server
    process = subprocess.Popen(
        [sys.executable, "-m", "server", "--host", "127.0.0.1", "--port", str(port)],
        cwd=ROOT,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    log.close()
    server = LiveServer(f"http://127.0.0.1:{port}", db_path, log_path, process)
    try:
        _wait_until_answering(server)
    except BaseException:
        stop_server(server)
        raise
    return server


def stop_server(server: LiveServer) -> None:
    if server.process.poll() is None:
        server.process.terminate()
        try:
            server.process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            server.process.kill()
            server.process.wait(timeout=15)


@pytest.fixture(scope="session")
def live_servers() -> Iterator[Callable[[Path], LiveServer]]:
    """Factory: one server per study config for the session; participants keep tests apart."""
    servers: dict[Path, LiveServer] = {}
    tmp = Path(tempfile.mkdtemp(prefix="pl-browser-"))

    def get(config: Path) -> LiveServer:
        if config not in servers:
            workdir = tmp / config.stem
            workdir.mkdir(parents=True, exist_ok=True)
            servers[config] = start_server(config, workdir)
        server = servers[config]
        if server.process.poll() is not None:
            pytest.fail(f"server for {config.name} died:\n{server.log_tail()}")
        return server

    try:
        yield get
    finally:
        for server in servers.values():
            stop_server(server)


@pytest.fixture
def short_server(live_servers: Callable[[Path], LiveServer]) -> LiveServer:
    return live_servers(SHORT_CONFIG)


# The paper's config with a 40 ms move delay instead of 300: the same mazes, policies, blocks and
# screens, and the whole run in about a third of the time (the delay is most of a run's length;
# it is the one thing this run does not test: test_rt_accuracy and the short study keep 300).
PAPER_MOVE_DELAY_MS = 40


@pytest.fixture
def paper_server(
    live_servers: Callable[[Path], LiveServer], tmp_path_factory: pytest.TempPathFactory
) -> LiveServer:
    text = PAPER_CONFIG.read_text(encoding="utf-8")
    fast = text.replace("move_delay_ms = 300 ", f"move_delay_ms = {PAPER_MOVE_DELAY_MS} ", 1)
    assert fast != text, "paper.toml's move_delay_ms line changed: update this fixture"
    config = tmp_path_factory.mktemp("paper") / "paper-fast.toml"
    config.write_text(fast, encoding="utf-8")
    return live_servers(config)


# --- Playwright -----------------------------------------------------------------------------------


# Module scope, not session: while sync Playwright runs, its event loop is the running loop of the
# main thread, and every later test calling asyncio.run() would fail.
@pytest.fixture(scope="module")
def pw_browser(chromium_path: str, chromium_args: list[str]) -> Iterator[Any]:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:  # pragma: no cover - dev dependency
        pytest.skip(f"chromium unavailable: playwright not installed ({exc})")
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=chromium_path, args=chromium_args, headless=True
        )
        try:
            yield browser
        finally:
            browser.close()


@pytest.fixture
def browser_context(pw_browser: Any) -> Iterator[Any]:
    context = pw_browser.new_context(viewport={"width": 1100, "height": 850})
    context.set_default_timeout(15_000)
    try:
        yield context
    finally:
        context.close()


@pytest.fixture
def page(browser_context: Any) -> Any:
    page = browser_context.new_page()
    errors: list[str] = []
    # Uncaught exceptions only: failed fetches while offline are expected console noise.
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.js_errors = errors  # inspected by the tests
    return page

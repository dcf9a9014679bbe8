"""Weak secrets stop the start; wrong bearer tokens are throttled like wrong passwords; both
throttles hold across worker processes (issue 11, item 4)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from fastapi import FastAPI

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # starlette's TestClient wants httpx2; nothing of ours
    from fastapi.testclient import TestClient

from server.admin.throttle import DatabaseThrottle
from server.app import create_app
from server.db.engine import create_tables, make_engine
from server.settings import ROOT, Settings
from tests.faults import harness
from tests.security.conftest import ADMIN_PASSWORD, ADMIN_TOKEN, make_settings


@pytest.mark.parametrize(
    ("name", "value"), [("admin_token", "abc"), ("admin_token", "t" * 31),
                        ("admin_password", "1"), ("admin_password", "p" * 11)],
)  # fmt: skip
def test_short_secrets_are_refused_outside_debug(tmp_path: Path, name: str, value: str) -> None:
    with pytest.raises(ValueError, match=f"APP_{name.upper()} is shorter than"):
        Settings(data_dir=tmp_path, **{name: value})
    assert Settings(data_dir=tmp_path, debug=True, **{name: value}).debug


def test_long_enough_secrets_start(tmp_path: Path) -> None:
    Settings(data_dir=tmp_path, admin_token="t" * 32, admin_password="p" * 12)


@pytest.mark.parametrize(
    "env", [{"APP_ADMIN_TOKEN": "abc"}, {"APP_ADMIN_PASSWORD": "1"}], ids=["token", "password"]
)
def test_python_m_server_exits_2_with_one_line(tmp_path: Path, env: dict[str, str]) -> None:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("APP_")}
    run = subprocess.run(
        [sys.executable, "-m", "server", "--port", str(harness.free_port())],
        cwd=ROOT,
        env={**clean, "APP_DATA_DIR": str(tmp_path), **env},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2
    refusals = [line for line in run.stderr.splitlines() if "cannot start" in line]
    assert len(refusals) == 1, run.stderr
    assert f"{next(iter(env))} is shorter than" in refusals[0]
    assert not [line for line in run.stderr.splitlines() if line.startswith(" ")], run.stderr


@pytest.fixture
def app(tmp_path: Path) -> Iterator[FastAPI]:
    application = create_app(make_settings(tmp_path))
    with TestClient(application):
        yield application


def from_address(app: FastAPI, address: str) -> TestClient:
    return TestClient(app, client=(address, 40000))


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_wrong_tokens_are_throttled_per_address(app: FastAPI) -> None:
    guesser = from_address(app, "192.0.2.10")
    statuses = [
        guesser.get("/api/admin/status.json", headers=bearer(f"guess-{i}")).status_code
        for i in range(5)
    ]
    assert statuses == [401] * 5
    locked = guesser.get("/api/admin/status.json", headers=bearer(ADMIN_TOKEN))
    assert locked.status_code == 429
    assert 1 <= int(locked.headers["retry-after"]) <= 60
    other = from_address(app, "192.0.2.11")
    assert other.get("/api/admin/status.json", headers=bearer(ADMIN_TOKEN)).status_code == 200
    # Logins are counted apart: the token guesser's password is still let through.
    assert login(guesser, ADMIN_PASSWORD).status_code == 303


def test_right_tokens_are_never_counted(app: FastAPI) -> None:
    client = from_address(app, "192.0.2.12")
    for _ in range(10):
        assert client.get("/api/admin/status.json", headers=bearer(ADMIN_TOKEN)).status_code == 200


def test_limits_storage_uri(tmp_path: Path) -> None:
    """APP_RATE_LIMIT_STORAGE: the same rule on a `limits` storage (memory:// here; redis://...
    in a deployment); an unknown scheme is refused at startup."""
    application = create_app(make_settings(tmp_path, rate_limit_storage="memory://"))
    with TestClient(application):
        client = from_address(application, "192.0.2.20")
        assert [login(client, "wrong").status_code for _ in range(5)] == [401] * 5
        assert login(client, ADMIN_PASSWORD).status_code == 429
    with pytest.raises(ValueError, match="APP_RATE_LIMIT_STORAGE"):
        create_app(make_settings(tmp_path, rate_limit_storage="nosuch://host"))


def test_database_throttle_locks_60_s_from_the_fifth_failure(
    database_url: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The moving window of the in-memory throttle it replaces: failures spread over 50 s, a
    lockout of 60 s from the 5th (a plain window would reopen 10 s after it)."""
    engine = make_engine(database_url)
    create_tables(engine)
    clock = {"now": 1_000_000.0}
    monkeypatch.setattr("time.time", lambda: clock["now"])
    throttle = DatabaseThrottle(engine, "login")
    try:
        for _ in range(5):
            assert throttle.allowed("10.0.0.1")
            throttle.failed("10.0.0.1")
            clock["now"] += 12.5
        clock["now"] -= 12.5
        assert not throttle.allowed("10.0.0.1")
        assert throttle.allowed("10.0.0.2")
        assert DatabaseThrottle(engine, "token").allowed("10.0.0.1")
        clock["now"] += 59.0
        assert not throttle.allowed("10.0.0.1")
        assert 1 <= throttle.retry_after("10.0.0.1") <= 2
        clock["now"] += 1.5
        assert throttle.allowed("10.0.0.1")
        # Four failures, then the oldest ages out: the next one is the 4th again, no lockout.
        for _ in range(4):
            throttle.failed("10.0.0.3")
            clock["now"] += 15.0
        throttle.failed("10.0.0.3")
        assert throttle.allowed("10.0.0.3")
    finally:
        engine.dispose()


def login(client: httpx.Client | TestClient, password: str) -> Any:
    page = client.get("/admin/login")
    found = re.search(r'name="login_token" value="([^"]+)"', page.text)
    assert found, page.text[:300]
    return client.post(
        "/admin/login",
        data={"password": password, "login_token": found.group(1)},
        follow_redirects=False,
    )


@pytest.mark.postgres
@pytest.mark.slow
def test_two_workers_share_the_throttles(tmp_path: Path, postgres_db_url: str) -> None:
    """`python -m server --workers 2` on PostgreSQL: one address gets 5 wrong passwords and 5
    wrong tokens in all, whichever worker each try reaches (a new connection per try)."""
    server = harness.LiveServer(tmp_path, postgres_db_url, workers=2)
    with server:
        tries = 12
        logins = []
        for _ in range(tries):
            with httpx.Client(base_url=server.url, timeout=30) as client:
                logins.append(login(client, "wrong").status_code)
        tokens = []
        for i in range(tries):
            with httpx.Client(base_url=server.url, timeout=30) as client:
                answer = client.get("/api/admin/status.json", headers=bearer(f"guess-{i}"))
                tokens.append(answer.status_code)
        workers = harness.query(postgres_db_url, "SELECT count(*) FROM auth_lockouts")
    assert logins == [401] * 5 + [429] * (tries - 5), logins
    assert tokens == [401] * 5 + [429] * (tries - 5), tokens
    assert workers == [(2,)]  # one lockout row per scope, shared by both workers

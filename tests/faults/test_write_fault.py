"""A short write fault: every write during it is a 503 (nothing acknowledged, nothing stored), the
server recovers by itself within seconds of its end, and /healthz says 503 with the reason while
it lasts (issue 11, item 1).

SQLite: the database file and its WAL are made immutable (`chattr +i`, as root); the -shm file is
left alone, since SQLite maps it into memory and a write through the mapping of an immutable file
kills the process (SIGBUS) rather than fail. PostgreSQL: the app's role loses its INSERT and
UPDATE privileges, or the database turns read-only for new sessions
(`default_transaction_read_only`) and every existing session is terminated, so the writer's
reconnect lands in a read-only session.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
import uuid
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import psycopg
import pytest
from fastapi import FastAPI

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # starlette's TestClient wants httpx2; nothing of ours
    from fastapi.testclient import TestClient

from server.app import create_app
from tests.conftest import PostgresServer
from tests.faults import harness
from tests.security.conftest import make_settings, prediction_body

RECOVERY_S = 5.0
WRITES_DURING_FAULT = 4


def chattr_works(path: Path) -> bool:
    if os.geteuid() != 0 or shutil.which("chattr") is None:
        return False
    probe = path / "chattr-probe"
    probe.write_text("x")
    try:
        ok = subprocess.run(["chattr", "+i", str(probe)], capture_output=True).returncode == 0
    finally:
        subprocess.run(["chattr", "-i", str(probe)], capture_output=True)
        probe.unlink()
    return ok


class Study:
    """One app (TestClient, server errors as responses) and one consented participant."""

    def __init__(self, app: FastAPI) -> None:
        self.app = app
        self.client = TestClient(app, raise_server_exceptions=False)
        entry = self.client.get("/", params={"participant": f"fault-{uuid.uuid4().hex[:8]}"})
        assert entry.status_code == 200, entry.text
        assert self.client.post("/api/consent", json={}).status_code == 200
        trials = self.client.get("/api/session").json()["trials"]
        # steps in order: moves are revealed one at a time, so count them, do not read them
        self.steps = [(t, s) for t in trials for s in range(t["steps"])]

    def next_body(self) -> dict[str, Any]:
        trial, step = self.steps.pop(0)
        return prediction_body(trial, step)

    def post(self, body: dict[str, Any]) -> Any:
        return self.client.post("/api/predictions", json=body)

    def enter(self) -> Any:
        """A new participant's entry and consent: the consent is the entry's first write."""
        client = TestClient(self.app, raise_server_exceptions=False)
        page = client.get("/", params={"participant": f"new-{uuid.uuid4().hex[:8]}"})
        assert page.status_code == 200, page.text
        return client.post("/api/consent", json={})

    def stored(self, client_ids: list[str]) -> int:
        services = self.app.state.services
        url = services.engine.url.render_as_string(hide_password=False)
        placeholders = ", ".join(f"'{c}'" for c in client_ids)
        sql = f"SELECT count(*) FROM predictions WHERE client_id IN ({placeholders})"
        return int(harness.query(url, sql)[0][0])


def run_fault(study: Study, fault: Callable[[], Any], undo: Callable[[], Any]) -> None:
    """The scenario on any backend: a write before, writes during the fault, recovery after."""
    assert study.post(study.next_body()).status_code == 200
    assert study.client.get("/healthz").status_code == 200

    bodies = [study.next_body() for _ in range(WRITES_DURING_FAULT)]
    fault()
    try:
        # Each write twice, as the outbox retries: a reconnect in the middle of the fault must
        # not turn the later ones into 500s.
        answers = [study.post(b) for b in bodies for _ in range(2)]
        entry = study.enter()
        health = study.client.get("/healthz")
        stored_during = study.stored([b["client_id"] for b in bodies])
    finally:
        undo()
    ended = time.monotonic()

    assert [a.status_code for a in answers] == [503] * len(answers), [a.text for a in answers]
    assert all(a.headers.get("retry-after") for a in answers)
    assert all("client_id" not in a.json() for a in answers)  # nothing acknowledged
    assert entry.status_code == 503, entry.text
    assert health.status_code == 503, health.text
    assert health.json()["status"] == "unavailable"
    assert health.json()["database"].startswith("cannot write: ")
    assert stored_during == 0

    # Recovery: the outbox's retries of the same payloads get stored, within seconds, no restart.
    pending = list(bodies)
    while pending and time.monotonic() - ended < RECOVERY_S:
        if study.post(pending[0]).status_code == 200:
            pending.pop(0)
        else:
            time.sleep(0.05)
    assert pending == [], f"not recovered {RECOVERY_S} s after the fault ended"
    assert study.enter().status_code == 200
    assert study.client.get("/healthz").status_code == 200
    assert study.stored([b["client_id"] for b in bodies]) == len(bodies)


@pytest.fixture
def sqlite_study(tmp_path: Path) -> Iterator[tuple[Study, Path]]:
    if not chattr_works(tmp_path):
        pytest.skip("needs root and a filesystem with chattr +i (ext4, xfs, btrfs)")
    db = tmp_path / "fault.sqlite3"
    app = create_app(make_settings(tmp_path, database_url=f"sqlite:///{db}"))
    with TestClient(app):
        yield Study(app), db


def test_sqlite_immutable_files_give_503_then_recover(sqlite_study: tuple[Study, Path]) -> None:
    study, db = sqlite_study
    files = [str(db), f"{db}-wal"]
    run_fault(
        study,
        lambda: subprocess.run(["chattr", "+i", *files], check=True),
        lambda: subprocess.run(["chattr", "-i", *files], check=True),
    )


@contextmanager
def postgres_role_database(server: PostgresServer) -> Iterator[tuple[str, str, str]]:
    """(app URL, database, role): a database owned by a role that is not a superuser, since a
    superuser ignores privileges."""
    suffix = uuid.uuid4().hex[:10]
    role, database = f"pl_app_{suffix}", f"pl_fault_{suffix}"
    server.admin(f'CREATE ROLE "{role}" LOGIN')
    server.admin(f'CREATE DATABASE "{database}" OWNER "{role}"')
    try:
        yield f"postgresql+psycopg://{role}@127.0.0.1:{server.port}/{database}", database, role
    finally:
        server.admin(f'DROP DATABASE IF EXISTS "{database}" WITH (FORCE)')
        server.admin(f'DROP ROLE IF EXISTS "{role}"')


def superuser_sql(server: PostgresServer, database: str, sql: str) -> None:
    with psycopg.connect(
        host="127.0.0.1", port=server.port, user="postgres", dbname=database, autocommit=True
    ) as conn:
        conn.execute(sql)


@pytest.fixture
def postgres_study(
    tmp_path: Path, postgres_server: PostgresServer
) -> Iterator[tuple[Study, str, str]]:
    with postgres_role_database(postgres_server) as (url, database, role):
        app = create_app(make_settings(tmp_path, database_url=url))
        with TestClient(app):
            yield Study(app), database, role


@pytest.mark.postgres
def test_postgres_revoked_privileges_give_503_then_recover(
    postgres_server: PostgresServer, postgres_study: tuple[Study, str, str]
) -> None:
    study, database, role = postgres_study
    tables = "ALL TABLES IN SCHEMA public"
    run_fault(
        study,
        lambda: superuser_sql(
            postgres_server, database, f'REVOKE INSERT, UPDATE ON {tables} FROM "{role}"'
        ),
        lambda: superuser_sql(
            postgres_server, database, f'GRANT INSERT, UPDATE ON {tables} TO "{role}"'
        ),
    )


@pytest.mark.postgres
def test_postgres_read_only_sessions_give_503_then_recover(
    postgres_server: PostgresServer, postgres_study: tuple[Study, str, str]
) -> None:
    study, database, _role = postgres_study

    def read_only() -> None:
        postgres_server.admin(f'ALTER DATABASE "{database}" SET default_transaction_read_only = on')
        # The setting reaches new sessions only: end the existing ones (the writer's among
        # them), so every reconnect during the fault is a read-only session.
        postgres_server.admin(
            "SELECT pg_terminate_backend(pid) FROM pg_stat_activity"
            f" WHERE datname = '{database}' AND pid <> pg_backend_pid()"
        )

    run_fault(
        study,
        read_only,
        lambda: postgres_server.admin(
            f'ALTER DATABASE "{database}" RESET default_transaction_read_only'
        ),
    )

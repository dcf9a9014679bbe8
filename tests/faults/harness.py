"""A real uvicorn server in a subprocess, and participants that drive the API of docs/api.md.

Everything targets 127.0.0.1 only; every loop here is bounded in count and in time.
"""

from __future__ import annotations

import asyncio
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Coroutine, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import httpx
import sqlalchemy
import sqlalchemy.exc
import sqlalchemy.pool

ROOT = Path(__file__).resolve().parents[2]
ADMIN_TOKEN = "fault-test-admin-token-0123456789abcdef"
ADMIN_PASSWORD = "fault-test-admin-password-0123456789"
SHORT_CONFIG = ROOT / "study_configs" / "short.toml"


T = TypeVar("T")


def in_thread(fn: Callable[[], T], timeout: float = 1800.0) -> T:
    """fn() in a fresh thread (no event loop registered there: see run_async), its result."""
    outcome: dict[str, Any] = {}

    def target() -> None:
        try:
            outcome["value"] = fn()
        except BaseException as exc:  # re-raised in the caller's thread
            outcome["error"] = exc

    thread = threading.Thread(target=target, name="in_thread", daemon=True)
    thread.start()
    thread.join(timeout)
    if thread.is_alive():
        raise TimeoutError(f"in_thread: not done after {timeout} s")
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]  # type: ignore[no-any-return]


def run_async(main: Callable[[], Coroutine[Any, Any, T]], timeout: float = 1800.0) -> T:
    """asyncio.run(main()) in a thread of its own.

    Playwright's sync API (the browser tests' session fixtures) leaves an event loop registered
    as running in the main thread, where asyncio.run() then refuses to start; a fresh thread has
    no loop. The coroutine is created inside that thread, so nothing is left unawaited.
    """
    return in_thread(lambda: asyncio.run(main()), timeout)


@contextmanager
def connection(database_url: str) -> Iterator[sqlalchemy.Connection]:
    """A short-lived connection in a transaction (SQLite file or PostgreSQL), committed at exit."""
    engine = sqlalchemy.create_engine(database_url, poolclass=sqlalchemy.pool.NullPool)
    try:
        with engine.begin() as conn:
            yield conn
    finally:
        engine.dispose()


def query(database_url: str, sql: str) -> list[tuple[Any, ...]]:
    """Rows of one read."""
    with connection(database_url) as conn:
        return [tuple(row) for row in conn.execute(sqlalchemy.text(sql))]


def integrity(database_url: str) -> str:
    """ "ok", or what is wrong: SQLite's `PRAGMA integrity_check`; on PostgreSQL, amcheck's
    `bt_index_check` (with every heap tuple looked up in the index) on each index of the tables
    that hold responses."""
    if database_url.startswith("sqlite"):
        return str(query(database_url, "PRAGMA integrity_check")[0][0])
    indexes = (
        "SELECT indexrelid::regclass::text FROM pg_index JOIN pg_class c ON c.oid = indrelid"
        " WHERE c.relname IN ('predictions', 'sessions')"
    )
    try:
        with connection(database_url) as conn:
            conn.execute(sqlalchemy.text("CREATE EXTENSION IF NOT EXISTS amcheck"))
            names = list(conn.execute(sqlalchemy.text(indexes)).scalars())
            for name in names:
                conn.execute(sqlalchemy.text("SELECT bt_index_check(:i, true)"), {"i": name})
    except sqlalchemy.exc.DBAPIError as exc:
        return f"amcheck: {exc.orig}"
    return "ok" if names else "no index checked"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def study_config() -> Path:
    return SHORT_CONFIG if SHORT_CONFIG.exists() else ROOT / "study_configs" / "paper.toml"


class LiveServer:
    """`python -m server` on 127.0.0.1:<port>, started, SIGKILLed and restarted at will."""

    def __init__(
        self,
        data_dir: Path,
        database_url: str | None = None,
        *,
        config: Path | None = None,
        extra_env: dict[str, str] | None = None,
        workers: int = 1,
    ) -> None:
        self.data_dir = data_dir
        self.database_url = database_url or f"sqlite:///{data_dir / 'study.sqlite3'}"
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.config = config or study_config()
        self.extra_env = extra_env or {}
        self.workers = workers
        self.proc: subprocess.Popen[bytes] | None = None
        self.log_path = data_dir / "server.log"
        self.starts = 0

    @property
    def sqlite_path(self) -> Path:
        return Path(self.database_url.removeprefix("sqlite:///"))

    def env(self) -> dict[str, str]:
        env = dict(os.environ)
        env.update(
            APP_DATABASE_URL=self.database_url,
            APP_STUDY_CONFIG=str(self.config),
            APP_DATA_DIR=str(self.data_dir),
            APP_ADMIN_PASSWORD=ADMIN_PASSWORD,
            APP_ADMIN_TOKEN=ADMIN_TOKEN,
            APP_SECRET_KEY="fault-test-secret-key-" + "k" * 40,
            APP_DEBUG="0",
            APP_ENTRY_RATE="100000/minute",  # every simulated participant comes from 127.0.0.1
        )
        env.update(self.extra_env)
        return env

    def start(self, timeout: float = 120.0) -> None:
        assert self.proc is None
        log = open(self.log_path, "ab")  # noqa: SIM115 - owned by the child's lifetime
        address = ["--host", "127.0.0.1", "--port", str(self.port)]
        command = [sys.executable, "-m", "server", *address, "--workers", str(self.workers)]
        self.proc = subprocess.Popen(
            command,
            cwd=ROOT,
            env=self.env(),
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        log.close()
        self.starts += 1
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}: {self.tail()}")
            try:
                if httpx.get(self.url + "/healthz", timeout=1.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"server did not answer /healthz in {timeout} s: {self.tail()}")

    def kill(self) -> None:
        """SIGKILL: no shutdown handler, no final commit, as in a crash."""
        if self.proc is not None:
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=30)
            self.proc = None

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=15)
            self.proc = None

    def tail(self, n: int = 4000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-n:]
        except OSError:
            return ""

    def __enter__(self) -> LiveServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


# --- participants -------------------------------------------------------------------------------

KEYS = ("up", "down", "left", "right")


@dataclass
class Response:
    """One prediction as the browser's outbox holds it: its payload never changes across retries."""

    payload: dict[str, Any]
    acked: dict[str, Any] | None = None
    attempts: int = 0


@dataclass
class Participant:
    external_id: str
    cookies: httpx.Cookies = field(default_factory=httpx.Cookies)
    trials: list[dict[str, Any]] = field(default_factory=list)


def prediction_payload(trial: dict[str, Any], step: int, rng: random.Random) -> dict[str, Any]:
    onset = rng.uniform(1000.0, 10_000_000.0)
    rt = rng.uniform(150.0, 1500.0)
    return {
        "client_id": str(uuid.uuid4()),
        "block": trial["block"],
        "maze_position": trial["maze_position"],
        "step": step,
        "key": rng.choice(KEYS),
        "rt_ms": rt,
        "onset_ts": onset,
        "key_ts": onset + rt,
        "time_origin": 1.7e12 + rng.uniform(0, 1e9),
        "early_presses": 0,
    }


def pending_steps(participant: Participant) -> list[tuple[dict[str, Any], int]]:
    """(trial, step) of every step the server has not stored, in the study's order."""
    todo = []
    for trial in participant.trials:
        answered = set(trial.get("answered", []))
        n_steps = trial["steps"]
        todo += [(trial, s) for s in range(n_steps) if s not in answered]
    return todo


class Unavailable(Exception):
    """The server could not be reached or did not answer (retry later, same payload)."""


async def call(
    client: httpx.AsyncClient,
    method: str,
    path: str,
    *,
    cookies: httpx.Cookies | None = None,
    json: Any = None,
    headers: dict[str, str] | None = None,
) -> httpx.Response:
    try:
        response = await client.request(method, path, cookies=cookies, json=json, headers=headers)
    except (httpx.TransportError, httpx.TimeoutException) as exc:
        raise Unavailable(str(exc)) from exc
    if response.status_code in (502, 503, 504):
        raise Unavailable(str(response.status_code))
    return response


async def with_retries(
    make_call: Any, *, deadline: float, backoff: float = 0.02, max_backoff: float = 0.5
) -> httpx.Response:
    """Retry `make_call()` on Unavailable with capped exponential backoff until `deadline`."""
    delay = backoff
    while True:
        try:
            return await make_call()
        except Unavailable:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(delay)
            delay = min(delay * 2, max_backoff)


async def join(client: httpx.AsyncClient, external_id: str, *, deadline: float) -> Participant:
    """Enter as `?participant=ID`, consent, and read the trials (the server is the truth)."""
    participant = Participant(external_id)

    await with_retries(lambda: _enter(client, participant), deadline=deadline)
    # Consent creates the session (one, however often it is retried) and sets its cookie.
    consent = await with_retries(
        lambda: call(client, "POST", "/api/consent", cookies=participant.cookies, json={}),
        deadline=deadline,
    )
    assert consent.status_code == 200, consent.text
    token = consent.cookies.get("pl_session")
    assert token, "no pl_session cookie at consent"
    participant.cookies = httpx.Cookies()
    participant.cookies.set("pl_session", token)
    await refresh(client, participant, deadline=deadline)
    return participant


async def _enter(client: httpx.AsyncClient, participant: Participant) -> httpx.Response:
    try:
        response = await client.get("/", params={"participant": participant.external_id})
    except (httpx.TransportError, httpx.TimeoutException) as exc:
        raise Unavailable(str(exc)) from exc
    if response.status_code != 200:
        raise Unavailable(f"entry {response.status_code}")
    token = response.cookies.get("pl_entry")
    assert token, "no pl_entry cookie at entry"
    participant.cookies = httpx.Cookies()
    participant.cookies.set("pl_entry", token)
    return response


async def refresh(client: httpx.AsyncClient, participant: Participant, *, deadline: float) -> None:
    response = await with_retries(
        lambda: call(client, "GET", "/api/session", cookies=participant.cookies), deadline=deadline
    )
    assert response.status_code == 200, response.text
    participant.trials = response.json()["trials"]


async def send_until_acked(
    client: httpx.AsyncClient,
    participant: Participant,
    response: Response,
    *,
    deadline: float,
    headers: dict[str, str] | None = None,
) -> None:
    """POST the same payload until acknowledged (200), as the browser's outbox does."""

    async def post() -> httpx.Response:
        response.attempts += 1
        return await call(
            client,
            "POST",
            "/api/predictions",
            cookies=participant.cookies,
            json=response.payload,
            headers=headers,
        )

    answer = await with_retries(post, deadline=deadline)
    assert answer.status_code == 200, f"{answer.status_code} {answer.text}"
    body = answer.json()
    assert body["client_id"] == response.payload["client_id"]
    response.acked = body


def make_client(
    base_url: str, *, keepalive: bool = True, timeout: float = 10.0
) -> httpx.AsyncClient:
    limits = httpx.Limits(max_connections=100, max_keepalive_connections=20 if keepalive else 0)
    return httpx.AsyncClient(base_url=base_url, timeout=timeout, limits=limits)

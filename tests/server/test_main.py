"""`python -m server`: the worker option refuses what would go wrong, and serves otherwise."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _env(tmp_path: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("APP_")}
    env.update(
        APP_DATABASE_URL=f"sqlite:///{tmp_path / 'db.sqlite3'}",
        APP_DATA_DIR=str(tmp_path),
        APP_ADMIN_TOKEN="test-token-0123456789abcdef",
        APP_SECRET_KEY="test-secret-0123456789abcdef0123456789",
        **extra,
    )
    return env


def test_several_workers_need_the_admin_password(tmp_path: Path) -> None:
    run = subprocess.run(
        [sys.executable, "-m", "server", "--workers", "2", "--port", str(_free_port())],
        cwd=REPO,
        env=_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2
    assert "needs APP_ADMIN_PASSWORD" in run.stderr


def test_two_workers_serve_the_study(tmp_path: Path) -> None:
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "server", "--workers", "2", "--port", str(port)],
        cwd=REPO,
        env=_env(tmp_path, APP_ADMIN_PASSWORD="a-real-password-for-tests"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                r = httpx.get(f"http://127.0.0.1:{port}/?participant=w1", timeout=5)
                break
            except httpx.TransportError:
                assert proc.poll() is None, "server exited"
                assert time.monotonic() < deadline, "server did not start"
                time.sleep(0.5)
        assert r.status_code == 200
        # No session before consent: the entry token; consent (on either worker) creates it.
        assert "pl_entry" in r.cookies and "pl_session" not in r.cookies
        c = httpx.post(
            f"http://127.0.0.1:{port}/api/consent", json={}, cookies=r.cookies, timeout=30
        )
        assert c.status_code == 200 and "pl_session" in c.cookies
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=60)

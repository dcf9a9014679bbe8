"""Proxy headers are believed only from APP_TRUSTED_PROXIES, so the login throttle and the audit see
the real client; log lines escape what a client sent (issue 11, item 3)."""

from __future__ import annotations

import logging
import re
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

from server.app import create_app
from server.logs import EscapingAccessFormatter, EscapingFormatter
from server.settings import Settings
from tests.faults import harness
from tests.security.conftest import ADMIN_PASSWORD, make_settings


def login_attempt(client: httpx.Client | TestClient, password: str, **headers: str) -> Any:
    page = client.get("/admin/login", headers=headers)
    found = re.search(r'name="login_token" value="([^"]+)"', page.text)
    assert found, page.text[:300]
    return client.post(
        "/admin/login",
        data={"password": password, "login_token": found.group(1)},
        headers=headers,
        follow_redirects=False,
    )


def test_forwarded_for_from_an_untrusted_peer_does_not_reset_the_throttle(
    tmp_path: Path,
) -> None:
    """The real server (`python -m server`), reached from 127.0.0.1 with a new X-Forwarded-For
    per try: the 6th try is refused, and the audit names 127.0.0.1, not the forged addresses."""
    with harness.LiveServer(tmp_path) as server, httpx.Client(base_url=server.url) as client:
        statuses = [
            login_attempt(client, "wrong", **{"X-Forwarded-For": f"198.51.100.{i}"}).status_code
            for i in range(1, 6)
        ]
        last = login_attempt(client, ADMIN_PASSWORD, **{"X-Forwarded-For": "198.51.100.99"})
        actors = harness.query(
            server.database_url, "SELECT actor FROM audit_log WHERE action = 'login_failed'"
        )
    assert statuses == [401] * 5
    assert last.status_code == 429
    assert {a for (a,) in actors} == {"address:127.0.0.1"}


@pytest.fixture
def proxied(tmp_path: Path) -> Iterator[FastAPI]:
    app = create_app(make_settings(tmp_path, trusted_proxies="127.0.0.1, 10.0.0.0/8"))
    with TestClient(app):
        yield app


def through(app: FastAPI, peer: str) -> TestClient:
    return TestClient(app, client=(peer, 40000))


def test_a_trusted_proxy_names_the_client(proxied: FastAPI) -> None:
    behind_nginx = through(proxied, "127.0.0.1")
    for _ in range(5):
        r = login_attempt(behind_nginx, "wrong", **{"X-Forwarded-For": "203.0.113.5"})
        assert r.status_code == 401
    # That client is locked out; another one behind the same proxy is not.
    assert login_attempt(
        behind_nginx, ADMIN_PASSWORD, **{"X-Forwarded-For": "203.0.113.5"}
    ).status_code == 429  # fmt: skip
    assert login_attempt(
        behind_nginx, ADMIN_PASSWORD, **{"X-Forwarded-For": "203.0.113.6"}
    ).status_code == 303  # fmt: skip
    # nginx appends the peer it saw: the client cannot pick its address by prepending one.
    spoofed = {"X-Forwarded-For": "203.0.113.6, 203.0.113.5"}
    assert login_attempt(behind_nginx, ADMIN_PASSWORD, **spoofed).status_code == 429


def test_an_untrusted_peer_and_a_malformed_value_are_not_believed(proxied: FastAPI) -> None:
    outsider = through(proxied, "192.0.2.1")
    for i in range(5):
        forged = {"X-Forwarded-For": f"203.0.113.{i}"}
        assert login_attempt(outsider, "wrong", **forged).status_code == 401
    assert login_attempt(outsider, ADMIN_PASSWORD).status_code == 429
    garbage = through(proxied, "10.1.2.3")
    for _ in range(5):
        forged = {"X-Forwarded-For": "not-an-address\tINFO forged"}
        assert login_attempt(garbage, "wrong", **forged).status_code == 401
    # Counted against the proxy's own address, since the value is not an IP address.
    assert login_attempt(through(proxied, "10.1.2.3"), ADMIN_PASSWORD).status_code == 429


def test_a_malformed_trusted_proxies_setting_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="APP_TRUSTED_PROXIES"):
        Settings(data_dir=tmp_path, trusted_proxies="127.0.0.1, nginx.local")


def record(message: str, *args: Any, exc: bool = False) -> logging.LogRecord:
    info = None
    if exc:
        try:
            raise ValueError("bad value\n2099-01-01 00:00:00 INFO forged")
        except ValueError:
            info = sys.exc_info()
    return logging.LogRecord("server", logging.INFO, __file__, 1, message, args, info)


def test_log_records_cannot_forge_lines() -> None:
    formatter = EscapingFormatter("%(levelname)s %(name)s: %(message)s")
    line = formatter.format(record("user agent %s", "Mozilla\r\nINFO server: forged\x1b[2J"))
    assert "\n" not in line and "\r" not in line and "\x1b" not in line
    assert "Mozilla\\r\\nINFO server: forged\\x1b[2J" in line
    with_traceback = formatter.format(record("failed", exc=True)).splitlines()
    assert with_traceback[0] == "INFO server: failed"
    assert all(line.startswith("    ") for line in with_traceback[1:])


def test_the_access_log_escapes_the_request_line() -> None:
    formatter = EscapingAccessFormatter('%(client_addr)s - "%(request_line)s" %(status_code)s')
    rec = logging.LogRecord(
        "uvicorn.access",
        logging.INFO,
        __file__,
        1,
        '%s - "%s %s HTTP/%s" %d',
        ("127.0.0.1:5", "GET", "/x\n2099-01-01 INFO forged", "1.1", 200),
        None,
    )
    line = formatter.format(rec)
    assert "\n" not in line
    assert "/x\\n2099-01-01 INFO forged" in line

"""The request head is bounded in size and in time on the real server (`python -m server`, raw
sockets on 127.0.0.1): a 50 MB header gets 431 and the connection closed, an idle or slow-loris
connection is closed after the header deadline, an idle keep-alive one after its timeout (issue 11,
item 6). Every wait here is bounded."""

from __future__ import annotations

import select
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.faults import harness

HEADER_TIMEOUT_S = 1.0
KEEP_ALIVE_S = 1
MAX_HEADER_BYTES = 16 * 1024


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[harness.LiveServer]:
    live = harness.LiveServer(
        tmp_path_factory.mktemp("limits"),
        extra_env={
            "APP_HEADER_TIMEOUT_S": str(HEADER_TIMEOUT_S),
            "APP_KEEP_ALIVE_TIMEOUT_S": str(KEEP_ALIVE_S),
            "APP_MAX_HEADER_BYTES": str(MAX_HEADER_BYTES),
        },
    )
    with live:
        yield live


def connect(server: harness.LiveServer) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", server.port), timeout=5)
    sock.setblocking(False)
    return sock


def read_until_closed(sock: socket.socket, limit_s: float) -> tuple[bytes, float | None]:
    """(what the server sent, seconds until it closed the connection, or None if still open)."""
    start = time.monotonic()
    data = b""
    while time.monotonic() - start < limit_s:
        ready, _, _ = select.select([sock], [], [], 0.05)
        if not ready:
            continue
        try:
            chunk = sock.recv(65536)
        except ConnectionResetError:
            return data, time.monotonic() - start
        if not chunk:
            return data, time.monotonic() - start
        data += chunk
    return data, None


def status_of(response: bytes) -> int:
    assert response.startswith(b"HTTP/1.1 "), response[:100]
    return int(response.split(b" ", 2)[1])


def test_a_50_mb_header_gets_431_and_the_connection_closed(server: harness.LiveServer) -> None:
    sock = connect(server)
    sock.sendall(b"GET /livez HTTP/1.1\r\nHost: test\r\nX-Big: ")
    chunk, sent, response = b"a" * 65536, 0, b""
    deadline = time.monotonic() + 30
    while sent < 50 * 1024 * 1024 and time.monotonic() < deadline:
        readable, writable, _ = select.select([sock], [sock], [], 0.5)
        if readable:
            try:
                response = sock.recv(65536)
            except ConnectionResetError:
                break
            break
        if writable:
            try:
                sent += sock.send(chunk)
            except (BrokenPipeError, ConnectionResetError):
                break
    rest, closed_after = read_until_closed(sock, 10)
    sock.close()
    assert status_of(response + rest) == 431
    assert closed_after is not None, "the connection was left open"
    assert sent < 10 * 1024 * 1024, f"the server read {sent} bytes before refusing"


def test_a_head_over_the_bound_in_one_chunk_gets_431(server: harness.LiveServer) -> None:
    sock = connect(server)
    big = b"b" * (MAX_HEADER_BYTES + 1000)
    sock.setblocking(True)
    sock.sendall(b"GET /livez HTTP/1.1\r\nHost: test\r\nX-Big: " + big + b"\r\n\r\n")
    sock.setblocking(False)
    response, closed_after = read_until_closed(sock, 10)
    sock.close()
    assert status_of(response) == 431
    assert closed_after is not None


def test_a_head_under_the_bound_is_served(server: harness.LiveServer) -> None:
    sock = connect(server)
    sock.setblocking(True)
    header = b"X-Fine: " + b"c" * (MAX_HEADER_BYTES // 2) + b"\r\n"
    sock.sendall(b"GET /livez HTTP/1.1\r\nHost: test\r\nConnection: close\r\n" + header + b"\r\n")
    sock.setblocking(False)
    response, _ = read_until_closed(sock, 10)
    sock.close()
    assert status_of(response) == 200


def test_an_idle_connection_is_closed_after_the_header_deadline(
    server: harness.LiveServer,
) -> None:
    sock = connect(server)
    response, closed_after = read_until_closed(sock, HEADER_TIMEOUT_S + 5)
    sock.close()
    assert closed_after is not None, "an idle connection was kept open"
    assert HEADER_TIMEOUT_S * 0.8 <= closed_after <= HEADER_TIMEOUT_S + 2
    assert response == b""


def test_a_slow_loris_is_answered_408_and_closed(server: harness.LiveServer) -> None:
    sock = connect(server)
    start = time.monotonic()
    trickle = b"GET /livez HTTP/1.1\r\nHost: test\r\n" + b"X-Slow: " + b"d" * 200
    response, closed = b"", False
    for byte in trickle:  # one byte every 50 ms: 12 s for the whole head, if it were let through
        try:
            sock.send(bytes([byte]))
        except (BrokenPipeError, ConnectionResetError):
            closed = True
            break
        data, closed_after = read_until_closed(sock, 0.05)
        response += data
        if closed_after is not None:
            closed = True
            break
    elapsed = time.monotonic() - start
    sock.close()
    assert closed, "the slow connection was kept open"
    assert elapsed <= HEADER_TIMEOUT_S + 3
    assert status_of(response) == 408


def test_an_idle_keep_alive_connection_is_closed(server: harness.LiveServer) -> None:
    sock = connect(server)
    sock.setblocking(True)
    sock.sendall(b"GET /livez HTTP/1.1\r\nHost: test\r\n\r\n")
    sock.setblocking(False)
    response, closed_after = read_until_closed(sock, KEEP_ALIVE_S + 5)
    sock.close()
    assert status_of(response) == 200
    assert closed_after is not None and closed_after <= KEEP_ALIVE_S + 2


def test_the_log_has_one_line_per_record(server: harness.LiveServer, tmp_path: Path) -> None:
    """A forwarded address is not believed from an untrusted peer, and a request line's control
    characters cannot start a line of their own in the log."""
    sock = connect(server)
    sock.setblocking(True)
    forged = "2099-01-01 00:00:00,000 INFO forged line"
    sock.sendall(
        b"GET /livez?x=%0a" + forged.replace(" ", "%20").encode() + b" HTTP/1.1\r\n"
        b"Host: test\r\nX-Forwarded-For: 203.0.113.7\r\nConnection: close\r\n\r\n"
    )
    sock.setblocking(False)
    response, _ = read_until_closed(sock, 10)
    sock.close()
    assert status_of(response) == 200
    time.sleep(0.3)
    log = server.tail(200_000)
    lines = [line for line in log.splitlines() if "/livez?x=" in line]
    assert lines and all("127.0.0.1" in line for line in lines)
    assert "203.0.113.7" not in log
    assert not any(line.startswith("2099-01-01") for line in log.splitlines())

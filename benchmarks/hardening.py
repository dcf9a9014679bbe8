"""What the hardening of issue 11 costs and saves, side by side with a checkout without it.

    .venv/bin/python benchmarks/hardening.py                      # this checkout only
    .venv/bin/python benchmarks/hardening.py --peer /path/to/old  # and a checkout without it

- request cost: the per-request cost, in process, of the layers a prediction now passes (the
  client-address and HEAD middlewares, the JSON content-type and repeated-key checks), median of
  7 runs of 100,000 calls each;
- header memory: the resident memory of `python -m server` (short.toml, SQLite) before and while
  10 connections each send a 20 MB header, for this checkout and the peer's.

Loopback only; every phase is bounded in time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import select
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
HEADER_BYTES = 20 * 1024 * 1024
CONNECTIONS = 10


def request_cost() -> tuple[float, float]:
    """(middlewares, JSON checks) in µs per request."""
    sys.path.insert(0, str(ROOT))
    from server.jsonbody import refuse_repeated_keys, require_json_content_type
    from server.middleware import ClientAddressMiddleware, HeadAsGetMiddleware

    async def app(scope: Any, receive: Any, send: Any) -> None:
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b"{}"})

    async def send(message: Any) -> None:
        pass

    async def receive() -> Any:
        return {"type": "http.request", "body": b""}

    scope = {"type": "http", "method": "POST", "path": "/api/predictions", "headers": [],
             "client": ("127.0.0.1", 1)}  # fmt: skip
    wrapped = ClientAddressMiddleware(HeadAsGetMiddleware(app), trusted_proxies=[])
    n = 100_000

    async def calls(target: Any) -> float:
        start = time.perf_counter()
        for _ in range(n):
            await target(dict(scope), receive, send)
        return (time.perf_counter() - start) / n * 1e6

    def median(fn: Any) -> float:
        return statistics.median(fn() for _ in range(7))

    bare = median(lambda: asyncio.run(calls(app)))
    layered = median(lambda: asyncio.run(calls(wrapped)))
    body = json.dumps({"client_id": str(uuid.uuid4()), "block": 1, "maze_position": 2, "step": 3,
                       "key": "up", "rt_ms": 512.25, "onset_ts": 1000.5, "key_ts": 1512.75,
                       "time_origin": 1.765e12, "early_presses": 0}).encode()  # fmt: skip

    def checks() -> float:
        start = time.perf_counter()
        for _ in range(n):
            require_json_content_type("application/json")
            refuse_repeated_keys(body, 10)
        return (time.perf_counter() - start) / n * 1e6

    return layered - bare, median(checks)


def rss_mib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) // 1024


def header_memory(root: Path) -> tuple[int, int]:
    """RSS (MiB) of `python -m server` in `root` before and while the big headers arrive."""
    data = Path(tempfile.mkdtemp(prefix="pl-hdr-"))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {"APP_DATABASE_URL": f"sqlite:///{data / 'db.sqlite3'}", "APP_DATA_DIR": str(data),
           "APP_STUDY_CONFIG": str(root / "study_configs" / "short.toml"),
           "APP_ADMIN_PASSWORD": "benchmark-password-0123", "PATH": "/usr/bin:/bin"}  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "server", "--port", str(port), "--log-level", "warning"],
        cwd=root,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise RuntimeError(f"{root}: the server did not start") from None
                time.sleep(0.2)
        time.sleep(1.0)
        before = rss_mib(proc.pid)
        socks = []
        for _ in range(CONNECTIONS):
            sock = socket.create_connection(("127.0.0.1", port))
            sock.sendall(b"GET /livez HTTP/1.1\r\nHost: x\r\nX-Big: ")
            sock.setblocking(False)
            socks.append([sock, 0])
        chunk = b"a" * 65536
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and any(0 <= n < HEADER_BYTES for _, n in socks):
            for entry in socks:
                sock, n = entry
                if not 0 <= n < HEADER_BYTES:
                    continue
                try:
                    if select.select([], [sock], [], 0)[1]:
                        entry[1] += sock.send(chunk)
                except OSError:
                    entry[1] = -1  # refused and closed by the server
        time.sleep(1.0)
        during = rss_mib(proc.pid)
        for sock, _ in socks:
            sock.close()
        return before, during
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--peer", type=Path, help="a checkout without the hardening")
    args = parser.parse_args()
    middlewares, checks = request_cost()
    cores = len(os.sched_getaffinity(0))
    print(f"machine: {cores} cores, Python {sys.version.split()[0]}")
    print("\n| per request (in process, median of 7) | µs |\n|---|---:|")
    print(f"| client-address + HEAD middlewares | {middlewares:.2f} |")
    print(f"| JSON content type + repeated-key check (prediction body) | {checks:.2f} |")
    print(f"\n| checkout | RSS before, MiB | with {CONNECTIONS} x 20 MB headers, MiB | added |")
    print("|---|---:|---:|---:|")
    for name, root in [("this", ROOT)] + ([("peer", args.peer.resolve())] if args.peer else []):
        before, during = header_memory(root)
        print(f"| {name} | {before} | {during} | {during - before} |")


if __name__ == "__main__":
    main()

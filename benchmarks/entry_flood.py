"""Entry flood benchmark: prediction latency of honest participants while anonymous clients hammer
the entry page (issue 11 item 5).

    .venv/bin/python benchmarks/entry_flood.py                       # this checkout
    .venv/bin/python benchmarks/entry_flood.py --root /tmp/base      # another checkout (before)

It starts `python -m server` of `--root` on 127.0.0.1 (SQLite, its own paper.toml, the entry rate
limit at its default unless --entry-rate), enters and consents `--participants` honest
participants (each from its own loopback address, 127.0.2.k, so the per-address limit is the
deployment's), then for `--duration` s runs them at human pace (load.py's open loop: every
1/2.5 s, latency from the press) while `--flood` clients (each from its own address, 127.0.1.k)
send `GET /` without a cookie back to back. Prints p50/p95/p99 of the honest predictions'
acknowledgements, the flood's answers by status, and the sessions the flood left in the database;
medians over --runs. Loopback only, bounded in time and count.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import httpx

HERE = Path(__file__).resolve().parents[1]
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from benchmarks.load import Participant, Result, human_pace  # noqa: E402
from tests.faults.harness import free_port  # noqa: E402


def start(root: Path, data: Path, entry_rate: str | None) -> tuple[subprocess.Popen[bytes], int]:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("APP_")}
    env.update(
        APP_DATABASE_URL=f"sqlite:///{data / 'flood.sqlite3'}",
        APP_STUDY_CONFIG=str(root / "study_configs" / "paper.toml"),
        APP_DATA_DIR=str(data),
        APP_ADMIN_TOKEN="flood-benchmark-admin-token-0123456789",
        APP_SECRET_KEY="flood-benchmark-secret-key-0123456789abcdef",
        PYTHONPATH=str(root),
    )
    if entry_rate:
        env["APP_ENTRY_RATE"] = entry_rate
    log = open(data / "server.log", "ab")  # noqa: SIM115 - the child's
    proc = subprocess.Popen(
        [sys.executable, "-m", "server", "--host", "127.0.0.1", "--port", str(port)],
        cwd=root,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited: {(data / 'server.log').read_text()[-2000:]}")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200:
                return proc, port
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    proc.kill()
    raise RuntimeError("server did not start")


async def honest(port: int, n: int, prefix: str) -> list[Participant]:
    """Enter and consent, each from its own address; works with either entry contract (a
    session at GET /, or an entry token and the session at consent)."""

    async def one(i: int) -> Participant:
        transport = httpx.AsyncHTTPTransport(local_address=f"127.0.2.{i + 1}")
        base = f"http://127.0.0.1:{port}"
        async with httpx.AsyncClient(base_url=base, transport=transport, timeout=120) as c:
            entry = await c.get("/", params={"participant": f"{prefix}-{i}"})
            entry.raise_for_status()
            (await c.post("/api/consent", json={})).raise_for_status()
            state = (await c.get("/api/session")).json()
            token = c.cookies.get("pl_session")
            assert token, "no session cookie"
            steps = [
                (t["block"], t["maze_position"], s)
                for t in state["trials"]
                for s in range(t.get("steps", len(t.get("actions", []))))
            ]
            return Participant(token, steps)

    sem = asyncio.Semaphore(8)

    async def limited(i: int) -> Participant:
        async with sem:
            return await one(i)

    return list(await asyncio.gather(*(limited(i) for i in range(n))))


async def flood(port: int, clients: int, until: float, statuses: Counter[int]) -> None:
    """`clients` loops of `GET /` without a cookie, each from its own address, until `until`."""

    async def one(k: int) -> None:
        transport = httpx.AsyncHTTPTransport(local_address=f"127.0.1.{k + 1}")
        async with httpx.AsyncClient(transport=transport, timeout=30) as c:
            while time.perf_counter() < until:
                try:
                    r = await c.get(f"http://127.0.0.1:{port}/")
                    statuses[r.status_code] += 1
                except httpx.HTTPError:
                    statuses[0] += 1
                c.cookies.clear()

    await asyncio.gather(*(one(k) for k in range(clients)))


def sessions_in(data: Path) -> int:
    conn = sqlite3.connect(data / "flood.sqlite3")
    try:
        return int(conn.execute("SELECT count(*) FROM sessions").fetchone()[0])
    finally:
        conn.close()


@dataclass
class Run:
    quiet: Result
    loaded: Result
    statuses: Counter[int]
    flood_rate: float
    new_sessions: int


async def once(port: int, args: argparse.Namespace, run: int, data: Path) -> Run:
    people = await honest(port, args.participants, f"honest-{run}")
    before = sessions_in(data)
    quiet = await human_pace(port, people, args.rate, args.quiet, seed=run)
    statuses: Counter[int] = Counter()
    t0 = time.perf_counter()
    flooding = asyncio.create_task(flood(port, args.flood, t0 + args.duration + 0.5, statuses))
    loaded = await human_pace(port, people, args.rate, args.duration, seed=run + 1000)
    await flooding
    rate = sum(statuses.values()) / (time.perf_counter() - t0)
    return Run(quiet, loaded, statuses, rate, sessions_in(data) - before)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, default=HERE, help="the checkout whose server runs")
    parser.add_argument("--participants", type=int, default=50)
    parser.add_argument("--flood", type=int, default=20)
    parser.add_argument("--rate", type=float, default=2.5, help="presses/s per participant")
    parser.add_argument("--duration", type=float, default=15.0, help="seconds under the flood")
    parser.add_argument("--quiet", type=float, default=5.0, help="seconds without it, first")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--entry-rate", default=None, help="APP_ENTRY_RATE (default: the app's)")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="pl-flood-") as tmp:
        for run in range(args.runs):
            data = Path(tmp) / f"run-{run}"
            data.mkdir()
            proc, port = start(args.root.resolve(), data, args.entry_rate)
            try:
                rows.append(asyncio.run(once(port, args, run, data)))
            finally:
                proc.terminate()
                proc.wait(timeout=30)

    med = statistics.median
    commit = subprocess.run(
        ["git", "-C", str(args.root), "rev-parse", "--short", "HEAD"],
        capture_output=True,
        text=True,
    ).stdout.strip()
    print(f"command: benchmarks/entry_flood.py {' '.join(sys.argv[1:])}")
    print(f"server: {args.root} at {commit}; {os.cpu_count()} cores; medians of {args.runs} runs")
    print(f"{args.participants} honest participants at {args.rate}/s each, {args.flood} flooders")
    for phase in ("quiet", "loaded"):
        res: list[Result] = [getattr(r, phase) for r in rows]
        each = ", ".join(f"{x.pct(95):.1f}" for x in res)
        print(
            f"{phase:>6}: predictions p50 {med(x.pct(50) for x in res):.1f} ms, "
            f"p95 {med(x.pct(95) for x in res):.1f} ms, p99 {med(x.pct(99) for x in res):.1f} ms,"
            f" errors {med(x.errors for x in res)}, unsent {med(x.unsent for x in res)}"
            f" (p95 of each run: {each})"
        )
    total: Counter[int] = Counter()
    for r in rows:
        total.update(r.statuses)
    print(f" flood: {med(r.flood_rate for r in rows):.0f} GET / per s; answers {dict(total)}")
    print(f" sessions the flood left per run: {med(r.new_sessions for r in rows)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

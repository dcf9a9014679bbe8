"""Load benchmark: participants at human pace and a saturation ramp against a real uvicorn.

    .venv/bin/python benchmarks/load.py                   # sqlite, postgres, postgres 2 workers
    .venv/bin/python benchmarks/load.py --backends sqlite --runs 1 --duration 5

For each backend it starts `python -m server` on 127.0.0.1 (PostgreSQL: a throwaway cluster on a
temporary directory, as the tests do), creates participants through the API, then:

- human pace: 20, 50, 200 participants, each pressing every 1/2.5 s (open loop: a press waits in
  the participant's outbox while the previous one is unacknowledged, and its latency counts from
  the moment it was pressed, so a slow server cannot hide its queue);
- saturation ramp: 4, 8, 16, 32, 64 connections sending predictions back to back; the best
  throughput is the maximum sustained predictions/s;
- baseline: the same ramp against POST /healthz (same app, same middleware, same JSON body, no
  database), and the ratio of the two maxima.

It prints p50/p95/p99 acknowledgement latency and throughputs, medians over --runs. Loopback only;
every phase is bounded in time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import statistics
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

KEYS = ("up", "down", "left", "right")


# --- a lean HTTP/1.1 keep-alive client: the load generator must cost far less than the server ----


class Connection:
    def __init__(self, port: int) -> None:
        self.port = port
        self.reader: asyncio.StreamReader | None = None
        self.writer: asyncio.StreamWriter | None = None

    async def open(self) -> None:
        self.reader, self.writer = await asyncio.open_connection("127.0.0.1", self.port)

    async def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
            try:
                await self.writer.wait_closed()
            except OSError:
                pass
            self.writer = None

    async def post(
        self,
        path: str,
        body: bytes,
        cookie: str | None,
        timeout: float = 30.0,
        cookie_name: str = "pl_session",
    ) -> tuple[int, bytes]:
        """One request on the kept-alive connection; any failure closes it (reopened next time).
        cookie: the session token, sent as `cookie_name` (a study at /s/{slug}/ has its own)."""
        try:
            return await asyncio.wait_for(self._post(path, body, cookie, cookie_name), timeout)
        except BaseException:
            await self.close()
            raise

    async def _post(
        self, path: str, body: bytes, cookie: str | None, cookie_name: str
    ) -> tuple[int, bytes]:
        if self.writer is None:
            await self.open()
        assert self.reader is not None and self.writer is not None
        head = (
            f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1:{self.port}\r\n"
            f"Content-Type: application/json\r\nContent-Length: {len(body)}\r\n"
        )
        if cookie:
            head += f"Cookie: {cookie_name}={cookie}\r\n"
        self.writer.write(head.encode() + b"\r\n" + body)
        status_line = await self.reader.readline()
        if not status_line:
            raise ConnectionError("closed")
        status = int(status_line.split()[1])
        length = 0
        close = False
        while True:
            line = await self.reader.readline()
            if line in (b"\r\n", b""):
                break
            name, _, value = line.decode("latin-1").partition(":")
            name = name.strip().lower()
            if name == "content-length":
                length = int(value)
            elif name == "connection" and value.strip().lower() == "close":
                close = True
        data = await self.reader.readexactly(length) if length else b""
        if close:
            await self.close()
        return status, data


NETWORK_ERRORS = (ConnectionError, OSError, asyncio.IncompleteReadError, TimeoutError)


# --- participants ---------------------------------------------------------------------------------


@dataclass
class Participant:
    token: str
    steps: list[tuple[int, int, int]]  # (block, maze_position, step) not yet answered
    next_index: int = 0
    endless: bool = False  # the no-op baseline's bodies: the same step forever

    def next_body(self, rng: random.Random) -> bytes | None:
        if self.next_index >= len(self.steps):
            if not self.endless:
                return None
            self.next_index = 0
        block, position, step = self.steps[self.next_index]
        self.next_index += 1
        onset = rng.uniform(1000.0, 1e6)
        rt = rng.uniform(200.0, 900.0)
        return json.dumps(
            {
                "client_id": str(uuid.uuid4()),
                "block": block,
                "maze_position": position,
                "step": step,
                "key": rng.choice(KEYS),
                "rt_ms": rt,
                "onset_ts": onset,
                "key_ts": onset + rt,
                "time_origin": 1.7e12,
                "early_presses": 0,
            }
        ).encode()


async def make_participants(base_url: str, n: int, prefix: str) -> list[Participant]:
    """Enter, consent and read the trials of `n` new participants, 8 at a time."""
    limits = httpx.Limits(max_connections=8)
    async with httpx.AsyncClient(base_url=base_url, timeout=300, limits=limits) as client:
        semaphore = asyncio.Semaphore(8)

        async def one(i: int) -> Participant:
            async with semaphore:
                entry = await client.get("/", params={"participant": f"{prefix}-{i}"})
                entry.raise_for_status()
                # No session before consent: the entry token, then consent creates the session.
                entry_token = entry.cookies.get("pl_entry")
                assert entry_token, "no pl_entry cookie"
                client.cookies.clear()
                consent = await client.post(
                    "/api/consent", json={}, cookies={"pl_entry": entry_token}
                )
                consent.raise_for_status()
                token = consent.cookies.get("pl_session")
                assert token, "no pl_session cookie"
                cookies = {"pl_session": token}
                client.cookies.clear()
                state = (await client.get("/api/session", cookies=cookies)).json()
                client.cookies.clear()
                steps = [
                    (t["block"], t["maze_position"], s)
                    for t in state["trials"]
                    for s in range(t.get("steps", len(t["actions"])))
                    if s not in set(t.get("answered", []))
                ]
                return Participant(token, steps)

        return list(await asyncio.gather(*(one(i) for i in range(n))))


async def drain(base_url: str, timeout: float = 180.0) -> None:
    """Wait until the server has worked off any backlog: a database request answers fast again.

    An overloaded phase leaves requests queued in the server after the client gave up on them;
    the next phase must not inherit them.
    """
    deadline = time.monotonic() + timeout
    async with httpx.AsyncClient(base_url=base_url, timeout=timeout) as client:
        while time.monotonic() < deadline:
            t0 = time.perf_counter()
            try:
                await client.get("/", params={"participant": "load-drain-probe"})
            except httpx.HTTPError:
                pass
            client.cookies.clear()
            if time.perf_counter() - t0 < 0.25:
                return
            await asyncio.sleep(0.5)


@dataclass
class Result:
    latencies_ms: list[float] = field(default_factory=list)
    acked: int = 0
    errors: int = 0  # non-200 answers and network errors
    unsent: int = 0  # presses due in the phase still queued behind an unacknowledged one at its end
    elapsed_s: float = 0.0

    def pct(self, q: float) -> float:
        if not self.latencies_ms:
            return float("nan")
        ordered = sorted(self.latencies_ms)
        return ordered[min(len(ordered) - 1, int(q / 100 * len(ordered)))]

    @property
    def rate(self) -> float:
        return self.acked / self.elapsed_s if self.elapsed_s else 0.0


async def human_pace(
    port: int, participants: list[Participant], rate_hz: float, duration_s: float, seed: int
) -> Result:
    """Every participant presses every 1/rate_hz s (jittered); latency from the press time.

    Bounded: nothing is sent after the phase's end + 10 s of grace; presses still queued then are
    counted as `unsent` (a server that cannot keep up shows there, not only in the p99).
    """
    result = Result()
    start = time.perf_counter() + 0.2
    end = start + duration_s
    hard_end = end + 10.0
    last_ack = [end]

    async def run(p: Participant, k: int) -> None:
        rng = random.Random(seed * 100_003 + k)
        conn = Connection(port)
        scheduled = start + rng.uniform(0, 1 / rate_hz)
        while scheduled < end:
            if time.perf_counter() > hard_end:
                while scheduled < end:
                    result.unsent += 1
                    scheduled += 1 / rate_hz
                break
            delay = scheduled - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            body = p.next_body(rng)
            if body is None:
                break
            try:
                timeout = max(0.5, hard_end - time.perf_counter())
                status, _ = await conn.post("/api/predictions", body, p.token, timeout)
            except NETWORK_ERRORS:
                status = 0
            done = time.perf_counter()
            if status == 200:
                result.acked += 1
                result.latencies_ms.append((done - scheduled) * 1000)
                last_ack[0] = max(last_ack[0], done)
            else:
                result.errors += 1
            scheduled += rng.uniform(0.5, 1.5) / rate_hz
        await conn.close()

    await asyncio.gather(*(run(p, k) for k, p in enumerate(participants)))
    # A server that falls behind acknowledges past the phase's end: rate over the real span.
    result.elapsed_s = last_ack[0] - start
    return result


async def closed_loop(
    port: int,
    concurrency: int,
    duration_s: float,
    pool: list[Participant] | None,
    seed: int,
) -> Result:
    """`concurrency` connections sending back to back; pool None = the no-op POST /healthz."""
    result = Result()
    rng = random.Random(seed)
    template = Participant("", [(1, 0, 0)], endless=True)
    warmup_end = time.perf_counter() + 0.5
    end = warmup_end + duration_s
    pool_iter = iter(pool or [])

    async def run() -> None:
        conn = Connection(port)
        participant = next(pool_iter, None) if pool is not None else template
        while participant is not None and time.perf_counter() < end:
            body = participant.next_body(rng)
            if body is None:
                participant = next(pool_iter, None)
                continue
            t0 = time.perf_counter()
            try:
                if pool is None:
                    status, _ = await conn.post("/healthz", body, None, timeout=10)
                else:
                    token = participant.token
                    status, _ = await conn.post("/api/predictions", body, token, timeout=10)
            except NETWORK_ERRORS:
                status = 0
            t1 = time.perf_counter()
            if t0 >= warmup_end and t1 <= end:
                if status == 200:
                    result.acked += 1
                    result.latencies_ms.append((t1 - t0) * 1000)
                else:
                    result.errors += 1
        await conn.close()

    await asyncio.gather(*(run() for _ in range(concurrency)))
    result.elapsed_s = duration_s
    return result


# --- one backend ----------------------------------------------------------------------------------


@dataclass
class BackendRun:
    human: dict[int, Result]
    ramp: dict[int, Result]
    baseline: dict[int, Result]

    @property
    def max_rate(self) -> float:
        return max(r.rate for r in self.ramp.values())

    @property
    def max_baseline(self) -> float:
        return max(r.rate for r in self.baseline.values())


async def bench_once(
    base_url: str, port: int, args: argparse.Namespace, run_index: int
) -> BackendRun:
    prefix = f"load-{run_index}-{uuid.uuid4().hex[:6]}"
    human: dict[int, Result] = {}
    for n in args.participants:
        people = await make_participants(base_url, n, f"{prefix}-h{n}")
        human[n] = await human_pace(port, people, args.rate, args.duration, seed=run_index)
        await drain(base_url)
    ramp: dict[int, Result] = {}
    baseline: dict[int, Result] = {}
    probe = (await make_participants(base_url, 1, f"{prefix}-probe"))[0]
    steps_each = max(1, len(probe.steps))
    for c in args.ramp:
        baseline[c] = await closed_loop(port, c, args.ramp_duration, None, seed=run_index)
        # Enough fresh participants for a generous 2,500 predictions/s over the phase.
        need = c + int(2500 * (args.ramp_duration + 1) / steps_each) + 1
        pool = await make_participants(base_url, need, f"{prefix}-r{c}")
        ramp[c] = await closed_loop(port, c, args.ramp_duration, pool, seed=run_index)
        await drain(base_url)
    return BackendRun(human, ramp, baseline)


def median(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def report(name: str, runs: list[BackendRun], args: argparse.Namespace) -> list[str]:
    lines = [f"### {name}  (median of {len(runs)} run(s))", ""]
    lines.append(
        "| participants | offered/s | acked/s | errors | unsent | p50 ms | p95 ms | p99 ms |"
    )
    lines.append("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for n in args.participants:
        rs = [r.human[n] for r in runs]
        lines.append(
            f"| {n} | {n * args.rate:.0f} | {median([r.rate for r in rs]):.1f} "
            f"| {median([float(r.errors) for r in rs]):.0f} "
            f"| {median([float(r.unsent) for r in rs]):.0f} "
            f"| {median([r.pct(50) for r in rs]):.1f} | {median([r.pct(95) for r in rs]):.1f} "
            f"| {median([r.pct(99) for r in rs]):.1f} |"
        )
    lines += ["", "| connections | predictions/s | p99 ms | no-op /healthz/s | no-op p99 ms |"]
    lines.append("|---:|---:|---:|---:|---:|")
    for c in args.ramp:
        lines.append(
            f"| {c} | {median([r.ramp[c].rate for r in runs]):.0f} "
            f"| {median([r.ramp[c].pct(99) for r in runs]):.1f} "
            f"| {median([r.baseline[c].rate for r in runs]):.0f} "
            f"| {median([r.baseline[c].pct(99) for r in runs]):.1f} |"
        )
    max_rate = median([r.max_rate for r in runs])
    max_base = median([r.max_baseline for r in runs])
    ratios = [r.max_rate / r.max_baseline for r in runs if r.max_baseline]
    p99s = [r.human[max(args.participants)].pct(99) for r in runs]
    lines += [
        "",
        f"max sustained predictions/s: {max_rate:.0f}; no-op baseline: {max_base:.0f}/s; "
        f"ratio {median(ratios):.2f} (target >= 0.5; each run: "
        f"{', '.join(f'{r:.2f}' for r in ratios)})",
        f"p99 at {max(args.participants)} participants: {median(p99s):.1f} ms "
        f"(target < 100 ms; each run: {', '.join(f'{p:.1f}' for p in p99s)})",
        "",
    ]
    return lines


async def bench_backend(
    name: str, database_url: str | None, workers: int, args: argparse.Namespace, tmp: Path
) -> list[str]:
    from tests.faults.harness import LiveServer

    data_dir = tmp / f"backend-{len(list(tmp.iterdir()))}"
    data_dir.mkdir()
    server = LiveServer(data_dir, database_url, workers=workers, config=args.config)
    server.start(timeout=300)
    try:
        runs = [await bench_once(server.url, server.port, args, i) for i in range(args.runs)]
    finally:
        server.stop()
    return report(name, runs, args)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backends", default="sqlite,postgres,postgres-2w")
    parser.add_argument("--participants", default="20,50,200")
    parser.add_argument("--rate", type=float, default=2.5, help="presses/s per participant")
    parser.add_argument("--duration", type=float, default=10.0, help="seconds per human-pace level")
    parser.add_argument("--ramp", default="4,8,16,32,64", help="connections per saturation step")
    parser.add_argument("--ramp-duration", type=float, default=4.0)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--config", type=Path, default=ROOT / "study_configs" / "paper.toml")
    args = parser.parse_args()
    args.participants = [int(x) for x in args.participants.split(",")]
    args.ramp = [int(x) for x in args.ramp.split(",")]
    backends = args.backends.split(",")

    out: list[str] = [
        f"command: {' '.join(['benchmarks/load.py', *sys.argv[1:]])}",
        f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}",
        "",
    ]
    from tests.conftest import PostgresServer, postgres_bindir

    with tempfile.TemporaryDirectory(prefix="pl-load-") as tmp_name:
        tmp = Path(tmp_name)
        pg: PostgresServer | None = None
        try:
            for name in backends:
                if name == "sqlite":
                    label = "sqlite (WAL, synchronous=FULL), 1 uvicorn worker"
                    out += asyncio.run(bench_backend(label, None, 1, args, tmp))
                elif name.startswith("postgres"):
                    if pg is None:
                        bindir = postgres_bindir()
                        if bindir is None:
                            out.append(f"{name}: skipped, no PostgreSQL binaries")
                            continue
                        pg = PostgresServer(bindir)
                        pg.start()
                    workers = 2 if name.endswith("2w") else 1
                    db = f"load_{workers}w_{uuid.uuid4().hex[:6]}"
                    pg.admin(f'CREATE DATABASE "{db}"')
                    label = f"postgresql, {workers} uvicorn worker{'s' if workers > 1 else ''}"
                    out += asyncio.run(bench_backend(label, pg.url(db), workers, args, tmp))
                else:
                    parser.error(f"unknown backend {name}")
                print("\n".join(out), flush=True)
                out = []
        finally:
            if pg is not None:
                pg.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())

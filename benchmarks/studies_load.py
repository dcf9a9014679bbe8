"""Entry and prediction throughput with 5 open studies against one, on the same server in the same
run (issue 12's figure).

    .venv/bin/python benchmarks/studies_load.py                 # 3 runs, sqlite
    .venv/bin/python benchmarks/studies_load.py --runs 1 --entries 40 --duration 3

One `python -m server` on 127.0.0.1 serves a folder of five study files (the paper's config under
five study ids: APP_STUDY_CONFIG as a folder, docs/studies.md). Each run measures, alternating
the two layouts so that drift of the noisy machine hits both alike:

- **one study**: every participant enters /s/bench-1/ (GET the page, consent, read the state),
  `--entries` of them 8 at a time: entries/s; then `--connections` connections send predictions
  back to back for `--duration` s to that study's API: predictions/s and p99;
- **5 studies**: the same, the participants spread round-robin over /s/bench-1/ … /s/bench-5/.

It prints medians over --runs and the ratio 5 studies / one study of each figure. Loopback
only; every phase is bounded in time.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import random
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.load import (  # noqa: E402
    NETWORK_ERRORS,
    Connection,
    Participant,
    Result,
    drain,
    median,
)

PAPER = ROOT / "study_configs" / "paper.toml"
SLUGS = tuple(f"bench-{i}" for i in range(1, 6))


@dataclass
class StudyParticipant:
    slug: str
    inner: Participant

    @property
    def path(self) -> str:
        return f"/s/{self.slug}/api/predictions"

    @property
    def cookie_name(self) -> str:
        return f"pl_session_{self.slug}"


def study_folder(tmp: Path) -> Path:
    """Five copies of the paper's config, each under its own study.id."""
    folder = tmp / "studies"
    folder.mkdir()
    text = PAPER.read_text(encoding="utf-8")
    for slug in SLUGS:
        copy = text.replace('id = "paper-v2"', f'id = "{slug}"', 1)
        assert f'id = "{slug}"' in copy, "paper.toml's study.id changed: update this script"
        (folder / f"{slug}.toml").write_text(copy, encoding="utf-8")
    return folder


async def enter_all(
    base_url: str, slugs: list[str], prefix: str
) -> tuple[list[StudyParticipant], float]:
    """One participant per slug in `slugs` (GET page, consent, state), 8 at a time: the
    participants and the seconds it took."""
    limits = httpx.Limits(max_connections=8)
    async with httpx.AsyncClient(base_url=base_url, timeout=300, limits=limits) as client:
        semaphore = asyncio.Semaphore(8)

        async def one(i: int, slug: str) -> StudyParticipant:
            async with semaphore:
                base = f"/s/{slug}"
                entry = await client.get(f"{base}/", params={"participant": f"{prefix}-{i}"})
                entry.raise_for_status()
                ticket = entry.cookies.get(f"pl_entry_{slug}")
                assert ticket, "no entry cookie"
                client.cookies.clear()
                consent = await client.post(
                    f"{base}/api/consent", json={}, cookies={f"pl_entry_{slug}": ticket}
                )
                consent.raise_for_status()
                token = consent.cookies.get(f"pl_session_{slug}")
                assert token, "no session cookie"
                client.cookies.clear()
                cookies = {f"pl_session_{slug}": token}
                state = (await client.get(f"{base}/api/session", cookies=cookies)).json()
                client.cookies.clear()
                steps = [
                    (t["block"], t["maze_position"], s)
                    for t in state["trials"]
                    for s in range(t.get("steps", len(t["actions"])))
                ]
                return StudyParticipant(slug, Participant(token, steps))

        t0 = time.perf_counter()
        people = await asyncio.gather(*(one(i, s) for i, s in enumerate(slugs)))
        return list(people), time.perf_counter() - t0


async def predictions(
    port: int, connections: int, duration_s: float, pool: list[StudyParticipant], seed: int
) -> Result:
    """`connections` connections sending predictions back to back, each to its participant's
    study (the pool's participants taken in turn)."""
    result = Result()
    rng = random.Random(seed)
    warmup_end = time.perf_counter() + 0.5
    end = warmup_end + duration_s
    pool_iter = iter(pool)

    async def run() -> None:
        conn = Connection(port)
        who = next(pool_iter, None)
        while who is not None and time.perf_counter() < end:
            body = who.inner.next_body(rng)
            if body is None:
                who = next(pool_iter, None)
                continue
            t0 = time.perf_counter()
            try:
                status, _ = await conn.post(
                    who.path, body, who.inner.token, timeout=10, cookie_name=who.cookie_name
                )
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

    await asyncio.gather(*(run() for _ in range(connections)))
    result.elapsed_s = duration_s
    return result


@dataclass
class LayoutRun:
    entries_per_s: float
    predictions: Result


async def one_layout(
    base_url: str, port: int, n_studies: int, args: argparse.Namespace, seed: int
) -> LayoutRun:
    prefix = f"sl-{n_studies}-{uuid.uuid4().hex[:6]}"
    slugs = [SLUGS[i % n_studies] for i in range(args.entries)]
    people, took = await enter_all(base_url, slugs, prefix)
    entries_per_s = len(people) / took
    # Enough participants for a generous 2,500 predictions/s over the phase.
    steps_each = max(1, len(people[0].inner.steps))
    need = max(0, int(2500 * (args.duration + 1) / steps_each) + args.connections - len(people))
    more, _ = await enter_all(
        base_url, [SLUGS[i % n_studies] for i in range(need)], f"{prefix}-pool"
    )
    pool = people + more
    random.Random(seed).shuffle(pool)
    result = await predictions(port, args.connections, args.duration, pool, seed)
    await drain(base_url)
    return LayoutRun(entries_per_s, result)


async def bench(args: argparse.Namespace, tmp: Path) -> list[str]:
    from tests.faults.harness import LiveServer

    folder = study_folder(tmp)
    data_dir = tmp / "data"
    data_dir.mkdir()
    server = LiveServer(data_dir, None, config=folder)
    server.start(timeout=300)
    runs: dict[int, list[LayoutRun]] = {1: [], 5: []}
    try:
        for i in range(args.runs):
            order = (1, 5) if i % 2 == 0 else (5, 1)
            for n in order:
                runs[n].append(await one_layout(server.url, server.port, n, args, seed=i))
    finally:
        server.stop()
    lines = [
        f"### one server, 5 open studies against one (median of {args.runs} run(s))",
        "",
        "| layout | entries/s | predictions/s | prediction p50 ms | p99 ms | errors |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for n, label in ((1, "one study"), (5, "5 studies")):
        rs = runs[n]
        lines.append(
            f"| {label} | {median([r.entries_per_s for r in rs]):.1f} "
            f"| {median([r.predictions.rate for r in rs]):.0f} "
            f"| {median([r.predictions.pct(50) for r in rs]):.1f} "
            f"| {median([r.predictions.pct(99) for r in rs]):.1f} "
            f"| {median([float(r.predictions.errors) for r in rs]):.0f} |"
        )
    entry_ratios = [
        f.entries_per_s / o.entries_per_s for f, o in zip(runs[5], runs[1], strict=True)
    ]
    rate_ratios = [
        f.predictions.rate / o.predictions.rate
        for f, o in zip(runs[5], runs[1], strict=True)
        if o.predictions.rate
    ]
    lines += [
        "",
        f"ratio 5 studies / one study: entries {median(entry_ratios):.2f} (each run: "
        f"{', '.join(f'{r:.2f}' for r in entry_ratios)}), predictions {median(rate_ratios):.2f} "
        f"(each run: {', '.join(f'{r:.2f}' for r in rate_ratios)})",
        "",
    ]
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--entries", type=int, default=100, help="participants entering per run")
    parser.add_argument("--connections", type=int, default=16)
    parser.add_argument("--duration", type=float, default=5.0, help="seconds of predictions")
    args = parser.parse_args()
    out = [
        f"command: {' '.join(['benchmarks/studies_load.py', *sys.argv[1:]])}",
        f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}",
        "",
    ]
    with tempfile.TemporaryDirectory(prefix="pl-studies-load-") as tmp_name:
        out += asyncio.run(bench(args, Path(tmp_name)))
    print("\n".join(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""10 participants send 3,000 responses while the server is SIGKILLed 25 times and restarted.

The clients behave as the browser's outbox does: a response keeps its client_id and payload across
retries and is retried until acknowledged. After every kill the database passes its integrity
check (SQLite: `PRAGMA integrity_check`; PostgreSQL: amcheck on the indexes) and holds every
response acknowledged so far; at the end it holds each response exactly once, under the client_id
it was first sent with. On SQLite and on PostgreSQL.
"""

from __future__ import annotations

import asyncio
import random
import time
from pathlib import Path

import pytest

from tests.faults import harness

pytestmark = pytest.mark.slow

N_CLIENTS = 10
N_RESPONSES = 3000
N_KILLS = 25
TIME_LIMIT_S = 900.0


def stored_predictions(database_url: str) -> dict[str, tuple[int, int]]:
    """client_id -> (trajectory_id, step) of every stored prediction."""
    rows = harness.query(database_url, "SELECT client_id, trajectory_id, step FROM predictions")
    return {client_id: (traj, step) for client_id, traj, step in rows}


def test_sigkill_restarts_lose_and_duplicate_nothing(tmp_path: Path, database_url: str) -> None:
    server = harness.LiveServer(tmp_path, database_url)
    server.start()
    deadline = time.monotonic() + TIME_LIMIT_S
    sent: list[harness.Response] = []
    acked: set[str] = set()
    checks: list[str] = []
    lost_after_kill: list[str] = []
    claimed = 0
    next_participant = 0

    async def worker(k: int) -> None:
        nonlocal claimed, next_participant
        rng = random.Random(k)
        async with harness.make_client(server.url, timeout=5.0) as client:
            while claimed < N_RESPONSES:
                next_participant += 1
                participant = await harness.join(
                    client, f"crash-{next_participant}", deadline=deadline
                )
                for trial, step in harness.pending_steps(participant):
                    if claimed >= N_RESPONSES:
                        return
                    claimed += 1
                    response = harness.Response(harness.prediction_payload(trial, step, rng))
                    sent.append(response)
                    await harness.send_until_acked(client, participant, response, deadline=deadline)
                    acked.add(response.payload["client_id"])

    async def killer() -> None:
        rng = random.Random(99)
        for i in range(1, N_KILLS + 1):
            threshold = i * N_RESPONSES // (N_KILLS + 1) + rng.randint(-20, 20)
            while len(acked) < threshold and time.monotonic() < deadline:
                await asyncio.sleep(0.01)
            await asyncio.to_thread(server.kill)
            # Every ack a client holds now was sent by the dead server: it must be on disk.
            acked_now = set(acked)
            checks.append(harness.integrity(database_url))
            on_disk = stored_predictions(database_url)
            lost_after_kill.extend(acked_now - on_disk.keys())
            await asyncio.to_thread(server.start)

    async def run() -> None:
        kill_task = asyncio.create_task(killer())
        await asyncio.gather(*(worker(k) for k in range(N_CLIENTS)))
        await kill_task

    try:
        harness.run_async(run)
    finally:
        server.stop()

    assert server.starts == N_KILLS + 1
    assert checks == ["ok"] * N_KILLS
    assert harness.integrity(database_url) == "ok"
    assert lost_after_kill == []
    stored = stored_predictions(database_url)
    assert len(sent) == N_RESPONSES
    assert len(acked) == N_RESPONSES
    # 0 lost: every acknowledged client_id is stored; 0 duplicates: one row per response and
    # per (trajectory, step), nothing else stored.
    assert acked <= stored.keys()
    assert len(stored) == N_RESPONSES
    assert len(set(stored.values())) == N_RESPONSES
    retried = sum(1 for r in sent if r.attempts > 1)
    assert retried > 0, "the kills never hit a request in flight"

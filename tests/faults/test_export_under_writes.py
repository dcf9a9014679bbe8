"""An export taken while participants keep writing is one consistent snapshot of the database.

Its row count lies between the database's counts just before and just after it; and, as the one
writer (server/db/writer.py) commits its batches in order and ids grow with them, its rows are
exactly the database's rows up to the largest id it contains: no row of that snapshot missing,
none from a later one. On SQLite and on PostgreSQL.
"""

from __future__ import annotations

import asyncio
import csv
import io
import random
import time
from pathlib import Path

import httpx
import pytest

from tests.faults import harness

pytestmark = pytest.mark.slow

N_WRITERS = 6
N_EXPORTS = 4
TIME_LIMIT_S = 300.0


def db_rows(database_url: str) -> list[tuple[int, str]]:
    return harness.query(database_url, "SELECT id, client_id FROM predictions ORDER BY id")


def test_export_during_writes_is_a_snapshot(tmp_path: Path, database_url: str) -> None:
    deadline = time.monotonic() + TIME_LIMIT_S
    results: list[tuple[int, int, set[str]]] = []
    stop = asyncio.Event()

    async def writer(base: str, k: int) -> None:
        rng = random.Random(k)
        async with harness.make_client(base) as client:
            j = 0
            while not stop.is_set() and time.monotonic() < deadline:
                participant = await harness.join(client, f"export-{k}-{j}", deadline=deadline)
                j += 1
                for trial, step in harness.pending_steps(participant):
                    if stop.is_set():
                        return
                    response = harness.Response(harness.prediction_payload(trial, step, rng))
                    await harness.send_until_acked(client, participant, response, deadline=deadline)

    async def exporter(server: harness.LiveServer) -> None:
        headers = {"Authorization": f"Bearer {harness.ADMIN_TOKEN}"}
        async with httpx.AsyncClient(base_url=server.url, timeout=60, headers=headers) as client:
            while len(db_rows(database_url)) < 50:
                await asyncio.sleep(0.1)
            for _ in range(N_EXPORTS):
                before = len(db_rows(database_url))
                response = await client.get("/api/admin/export/predictions.csv")
                after = len(db_rows(database_url))
                assert response.status_code == 200, response.text
                rows = list(csv.DictReader(io.StringIO(response.text)))
                results.append((before, after, {row["client_id"] for row in rows}))
                assert len(rows) == len(results[-1][2])
                await asyncio.sleep(0.3)
        stop.set()

    async def run(server: harness.LiveServer) -> None:
        writers = [asyncio.create_task(writer(server.url, k)) for k in range(N_WRITERS)]
        try:
            await exporter(server)
        finally:
            stop.set()
            await asyncio.gather(*writers)

    with harness.LiveServer(tmp_path, database_url) as server:
        harness.run_async(lambda: run(server))
        final = db_rows(database_url)

    id_of = {client_id: row_id for row_id, client_id in final}
    grew = False
    for before, after, exported in results:
        assert before <= len(exported) <= after
        grew = grew or after > before
        assert exported <= id_of.keys()
        boundary = max(id_of[c] for c in exported)
        assert exported == {c for row_id, c in final if row_id <= boundary}
    assert grew, "no export overlapped a write: the test proved nothing"

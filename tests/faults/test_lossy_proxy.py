"""A loopback proxy drops 20% of the responses after the server has committed them.

The client never learns whether such a response was stored, so it retries with the same
client_id; the server must answer with the original acknowledgement and store nothing twice.
On SQLite and on PostgreSQL.
"""

from __future__ import annotations

import asyncio
import random
import time
from pathlib import Path

import pytest

from tests.faults import harness

pytestmark = pytest.mark.slow

DROP_RATE = 0.2
N_CLIENTS = 10
PARTICIPANTS_PER_CLIENT = 2
TIME_LIMIT_S = 300.0


class DroppingProxy:
    """TCP proxy on 127.0.0.1: one upstream connection per client connection (Connection: close).

    It forwards the request, reads the whole response (so the server has finished the request and
    committed), then drops it with probability `drop_rate` when the request was a prediction.
    """

    def __init__(self, upstream_port: int, drop_rate: float, seed: int) -> None:
        self.upstream_port = upstream_port
        self.drop_rate = drop_rate
        self.rng = random.Random(seed)
        self.port = 0
        self.dropped = 0
        self.forwarded = 0
        self.server: asyncio.Server | None = None

    async def start(self) -> None:
        self.server = await asyncio.start_server(self.handle, "127.0.0.1", 0)
        self.port = self.server.sockets[0].getsockname()[1]

    async def stop(self) -> None:
        if self.server is not None:
            self.server.close()
            await self.server.wait_closed()

    async def handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.upstream_port)
        except OSError:
            writer.close()
            return
        first = b""

        async def client_to_upstream() -> None:
            nonlocal first
            while data := await reader.read(65536):
                if not first:
                    first = data
                up_writer.write(data)
                await up_writer.drain()

        pump = asyncio.create_task(client_to_upstream())
        try:
            response = await asyncio.wait_for(up_reader.read(-1), timeout=30)  # until upstream EOF
            is_prediction = first.startswith(b"POST /api/predictions ")
            if is_prediction and response and self.rng.random() < self.drop_rate:
                self.dropped += 1
            else:
                self.forwarded += 1
                writer.write(response)
                await writer.drain()
        except (OSError, TimeoutError):
            pass
        finally:
            pump.cancel()
            up_writer.close()
            writer.close()


def test_dropped_acknowledgements_store_each_response_once(
    tmp_path: Path, database_url: str
) -> None:
    deadline = time.monotonic() + TIME_LIMIT_S
    sent: list[harness.Response] = []
    retry_acks_match: list[bool] = []

    async def run(server: harness.LiveServer) -> DroppingProxy:
        proxy = DroppingProxy(server.port, DROP_RATE, seed=7)
        await proxy.start()
        base = f"http://127.0.0.1:{proxy.port}"

        async def worker(k: int) -> None:
            rng = random.Random(k)
            async with harness.make_client(base, keepalive=False) as client:
                client.headers["Connection"] = "close"
                for j in range(PARTICIPANTS_PER_CLIENT):
                    participant = await harness.join(client, f"lossy-{k}-{j}", deadline=deadline)
                    for trial, step in harness.pending_steps(participant):
                        response = harness.Response(harness.prediction_payload(trial, step, rng))
                        sent.append(response)
                        await harness.send_until_acked(
                            client, participant, response, deadline=deadline
                        )
                        if response.attempts > 1:
                            # The retry's ack is the original one: received_at of the first commit.
                            # (through the same lossy proxy, hence retried too)
                            again = await harness.with_retries(
                                lambda p=participant, r=response: harness.call(
                                    client, "POST", "/api/predictions",
                                    cookies=p.cookies, json=r.payload,
                                ),
                                deadline=deadline,
                            )  # fmt: skip
                            retry_acks_match.append(
                                again.status_code == 200 and again.json() == response.acked
                            )

        try:
            await asyncio.gather(*(worker(k) for k in range(N_CLIENTS)))
        finally:
            await proxy.stop()
        return proxy

    with harness.LiveServer(tmp_path, database_url) as server:
        proxy = harness.run_async(lambda: run(server))

    rows = harness.query(database_url, "SELECT client_id, trajectory_id, step FROM predictions")
    conflicts = harness.query(database_url, "SELECT count(*) FROM submission_conflicts")[0][0]

    stored = {client_id for client_id, _, _ in rows}
    assert len(sent) > 400
    assert proxy.dropped > 0.1 * len(sent), (proxy.dropped, len(sent))
    assert stored == {r.payload["client_id"] for r in sent}  # every response stored
    assert len(rows) == len(sent)  # none twice
    assert len({(t, s) for _, t, s in rows}) == len(rows)
    assert conflicts == 0  # a retry of the same payload is never a conflict
    assert retry_acks_match and all(retry_acks_match)

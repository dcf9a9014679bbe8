"""/healthz (can the database take writes?), /livez (is the process up?) and the load benchmark's
no-op POST /healthz (docs/operations.md, Monitoring).

/healthz reports the outcome of the writer's latest batch (server/db/writer.py); when that is more
than PROBE_AFTER_S old it first commits a one-row test write through the writer, so an idle server
is checked for real and a busy one costs nothing extra (its batches are the check).
"""

from __future__ import annotations

import asyncio
import json
import time

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from sqlalchemy import Connection
from sqlalchemy.dialects import postgresql, sqlite

from server.clock import utcnow
from server.db.models import HealthProbe
from server.db.writer import CommitFailed, Writer
from server.deps import ServicesDep

PROBE_AFTER_S = 1.0
PROBE_TIMEOUT_S = 5.0
NO_STORE = {"Cache-Control": "no-store"}

router = APIRouter(include_in_schema=False)


def probe_write(conn: Connection) -> None:
    """Rewrite the health_probe row (an upsert: workers of one database may probe at once)."""
    table = HealthProbe.__table__
    module = postgresql if conn.dialect.name == "postgresql" else sqlite
    stmt = module.insert(table).values(id=1, probed_at=utcnow())
    conn.execute(
        stmt.on_conflict_do_update(
            index_elements=[table.c.id], set_={"probed_at": stmt.excluded.probed_at}
        )
    )


async def database_problem(writer: Writer) -> str | None:
    """None if the database takes writes, else why not (one line)."""
    if not writer.running:
        return "the writer is not running"
    latest = writer.health
    if latest is None or time.monotonic() - latest.at > PROBE_AFTER_S:
        try:
            await asyncio.wait_for(writer.submit(probe_write), PROBE_TIMEOUT_S)
        except CommitFailed as exc:
            return f"cannot write: {exc}"
        except TimeoutError:
            return f"cannot write: a test write did not finish within {PROBE_TIMEOUT_S:g} s"
        latest = writer.health
    if latest is not None and latest.error is not None:
        return f"cannot write: {latest.error}"
    return None


@router.get("/healthz")
async def healthz(services: ServicesDep) -> JSONResponse:
    """Readiness: 200 if the database takes writes, else 503 with the reason."""
    problem = await database_problem(services.writer)
    if problem is None:
        return JSONResponse({"status": "ok", "database": "writable"}, headers=NO_STORE)
    return JSONResponse(
        {"status": "unavailable", "database": problem},
        status_code=503,
        headers={**NO_STORE, "Retry-After": "1"},
    )


@router.get("/livez")
async def livez() -> dict[str, str]:
    """Liveness: the process answers; touches no database (a no-op baseline for benchmarks)."""
    return {"status": "ok"}


@router.post("/healthz")
async def healthz_post(request: Request) -> dict[str, str]:
    """The load benchmark's no-op baseline for writes: parses a JSON body like a prediction,
    stores nothing (benchmarks/load.py)."""
    try:
        json.loads(await request.body())
    except ValueError:
        return {"status": "invalid json"}
    return {"status": "ok"}

"""/api/admin/...: live status, analysis, exports, withdraw/delete (admin session or bearer
token). Routes only: each parses, calls server/admin/service.py or export.py, and answers."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse

from server.admin import export, service
from server.admin.auth import AdminDep
from server.clock import utcnow
from server.deps import DbDep, ReadDbDep, RuntimeDep, ServicesDep
from server.jsonbody import StrictJsonRoute

router = APIRouter(prefix="/api/admin", tags=["admin"], route_class=StrictJsonRoute)

MEDIA = {"csv": "text/csv; charset=utf-8", "json": "application/json"}


@router.get("/status.json")
def status(
    db: ReadDbDep,
    runtime: RuntimeDep,
    principal: AdminDep,
    abandon_after_minutes: Annotated[int | None, Query(ge=1, le=100_000)] = None,
) -> dict[str, Any]:
    """Live dashboard data: sessions, derived status, progress, flags, counts per policy order."""
    return service.status_data(db, runtime, abandon_after_minutes)


@router.get("/analysis.json")
def analysis_json(
    db: ReadDbDep,
    runtime: RuntimeDep,
    principal: AdminDep,
    exclude_first: bool | None = None,
    outlier_sd: Annotated[float | None, Query(ge=0, le=100)] = None,
) -> dict[str, Any]:
    """The paper's analysis of the current study: Table 1, heatmap cells, questionnaire,
    rankings."""
    options = service.analysis_options(runtime, exclude_first, outlier_sd)
    return service.run_analysis(db, runtime, options)


@router.post("/participants/withdraw")
def withdraw(target: service.Target, db: DbDep, principal: AdminDep) -> dict[str, Any]:
    """Mark a participant's sessions withdrawn (by session, participant or Prolific id); audited."""
    return service.apply_action(db, principal, "withdraw", target)


@router.post("/participants/delete")
def delete(target: service.Target, db: DbDep, principal: AdminDep) -> dict[str, Any]:
    """Delete a participant and every row they produced; the audit record stays."""
    return service.apply_action(db, principal, "delete", target)


def _export_route(table: str, fmt: Literal["csv", "json"]) -> None:
    def handler(services: ServicesDep, principal: AdminDep) -> StreamingResponse:
        return StreamingResponse(
            export.stream_table(services.read_sessionmaker, table, fmt),
            media_type=MEDIA[fmt],
            headers={"Content-Disposition": f'attachment; filename="{table}.{fmt}"'},
        )

    handler.__name__ = f"export_{table}_{fmt}"
    handler.__doc__ = f"Streamed export of {table} as {fmt.upper()} (one row per database row)."
    router.add_api_route(f"/export/{table}.{fmt}", handler, methods=["GET"], name=handler.__name__)


for _table in export.TABLES:
    for _fmt in ("csv", "json"):
        _export_route(_table, _fmt)  # type: ignore[arg-type]


@router.get("/export/bundle.zip")
def export_bundle(services: ServicesDep, principal: AdminDep) -> StreamingResponse:
    """Every export, the codebook, the study configs, the solver version and SHA-256 per file."""
    runtime = services.runtime
    stamp = utcnow().strftime("%Y%m%dT%H%M%SZ")
    return StreamingResponse(
        export.stream_bundle(services.read_sessionmaker, runtime.config_text, runtime.config_id),
        media_type="application/zip",
        headers={"Content-Disposition": f'attachment; filename="predictability-{stamp}.zip"'},
    )

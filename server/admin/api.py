"""/api/admin/...: live status, the sessions list and one session, analysis (with its tables as
CSV and figures as SVG), exports, pilot links, withdraw/delete, manual exclusions (admin session
or bearer token). Routes only: each parses, calls a service (service.py, sessions.py,
participant_view.py) or export.py, and answers.

`study_router` holds what belongs to one study: it is served twice, under /api/admin for the
default study and under /api/admin/studies/{slug} for any study (server/app.py)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.responses import Response, StreamingResponse
from starlette.concurrency import run_in_threadpool

from server.admin import export, participant_view, pilot, service, sessions
from server.admin.auth import AdminDep, require_admin
from server.analysis import outputs
from server.clock import utcnow
from server.deps import DbDep, ReadDbDep, RuntimeDep, ServicesDep
from server.jsonbody import StrictJsonRoute

router = APIRouter(prefix="/api/admin", tags=["admin"], route_class=StrictJsonRoute)
# The admin check runs first (a router dependency is solved before the handler's own): an
# anonymous request learns nothing about which slugs exist (401, never 404).
study_router = APIRouter(
    tags=["admin"], route_class=StrictJsonRoute, dependencies=[Depends(require_admin)]
)
STUDY_PREFIXES = ("/api/admin", "/api/admin/studies/{slug}")

MEDIA = {"csv": "text/csv; charset=utf-8", "json": "application/json"}


IncludeQuery = Annotated[service.Include | None, Query(description="pilot: the pilot sessions too")]


@study_router.get("/status.json")
def status(
    db: ReadDbDep,
    runtime: RuntimeDep,
    principal: AdminDep,
    abandon_after_minutes: Annotated[int | None, Query(ge=1, le=100_000)] = None,
    include: IncludeQuery = None,
) -> dict[str, Any]:
    """Live dashboard data: sessions, derived status, progress, flags, counts per policy order."""
    return service.status_data(db, runtime, abandon_after_minutes, include == "pilot")


@study_router.get("/analysis.json")
def analysis_json(
    db: ReadDbDep,
    runtime: RuntimeDep,
    services: ServicesDep,
    principal: AdminDep,
    query: Annotated[service.AnalysisQuery, Query()],
) -> dict[str, Any]:
    """The analysis of the current study: exclusions, Table 1, heatmap cells, questionnaire,
    rankings (query parameters override the config's [analysis] defaults)."""
    options = service.analysis_options(runtime, query)
    return service.run_analysis(db, runtime, options, services.analysis_cache)


@study_router.get("/sessions.json")
def sessions_list(
    db: ReadDbDep,
    runtime: RuntimeDep,
    services: ServicesDep,
    principal: AdminDep,
    query: Annotated[sessions.SessionQuery, Query()],
) -> dict[str, Any]:
    """Sessions filtered (status, pilot, exclusion rule, start date, condition order, quality
    flag, id text), sorted and paged, each with its status data and the rules excluding it."""
    return sessions.list_sessions(db, runtime, query, services.analysis_cache)


@study_router.get("/sessions/{session_id}.json")
def session_detail(
    session_id: str,
    db: ReadDbDep,
    runtime: RuntimeDep,
    services: ServicesDep,
    principal: AdminDep,
) -> dict[str, Any]:
    """One session: assignment, every trial with layout, path, predictions and page events on
    its time line, questionnaires, final answers, exclusion status."""
    detail = participant_view.session_detail(db, runtime, session_id[:64], services.analysis_cache)
    if detail is None:
        raise HTTPException(404, f"no session with id {session_id[:64]!r}")
    return detail


@study_router.get("/analysis/tables/{name}.csv")
def analysis_table(
    name: str,
    db: ReadDbDep,
    runtime: RuntimeDep,
    services: ServicesDep,
    principal: AdminDep,
    query: Annotated[service.AnalysisQuery, Query()],
) -> Response:
    """One table of the analysis as CSV, the file `python -m server.analysis --out` writes."""
    result = _cached_analysis(db, runtime, services, query)
    return _download(outputs.table_csv(result, name), MEDIA["csv"], f"{name}.csv", "table")


@study_router.get("/analysis/figures/{name}.svg")
def analysis_figure(
    name: str,
    db: ReadDbDep,
    runtime: RuntimeDep,
    services: ServicesDep,
    principal: AdminDep,
    query: Annotated[service.AnalysisQuery, Query()],
) -> Response:
    """One figure of the analysis as SVG, the file `python -m server.analysis --out` writes."""
    result = _cached_analysis(db, runtime, services, query)
    return _download(outputs.figure_svg(result, name), "image/svg+xml", f"{name}.svg", "figure")


def _cached_analysis(
    db: ReadDbDep, runtime: RuntimeDep, services: ServicesDep, query: service.AnalysisQuery
) -> dict[str, Any]:
    options = service.analysis_options(runtime, query)
    return service.run_analysis(db, runtime, options, services.analysis_cache)


def _download(body: str | None, media_type: str, filename: str, what: str) -> Response:
    """A file of the analysis as an attachment; 404 when the analysis has no such file."""
    if body is None:
        name = filename.rsplit(".", 1)[0]
        raise HTTPException(404, f"no analysis {what} named {name!r}")
    return Response(
        body,
        media_type=media_type,
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


@router.post("/participants/exclude")
def exclude(target: service.ExclusionTarget, db: DbDep, principal: AdminDep) -> dict[str, Any]:
    """Exclude a session from the analysis (the manual rule), with a reason; audited."""
    return service.set_manual_exclusion(db, principal, "exclude", target)


@router.post("/participants/include")
def include_participant(
    target: service.ExclusionTarget, db: DbDep, principal: AdminDep
) -> dict[str, Any]:
    """Revoke a session's manual exclusion, with a reason; audited."""
    return service.set_manual_exclusion(db, principal, "include", target)


@study_router.post("/pilot-links")
def create_pilot_link(
    request: Request, services: ServicesDep, principal: AdminDep
) -> dict[str, str]:
    """A new pilot link (signed, expires after APP_PILOT_LINK_DAYS): its session is marked pilot.
    The default study's link is /?…, a study's /s/{slug}/?…; a link works for its study only."""
    return pilot.create_pilot_link(services, request.path_params.get("slug", ""))


@router.post("/participants/withdraw")
def withdraw(target: service.Target, db: DbDep, principal: AdminDep) -> dict[str, Any]:
    """Mark a participant's sessions withdrawn (by session, participant or Prolific id); audited."""
    return service.apply_action(db, principal, "withdraw", target)


@router.post("/participants/delete")
def delete(target: service.Target, db: DbDep, principal: AdminDep) -> dict[str, Any]:
    """Delete a participant and every row they produced; the audit record stays."""
    return service.apply_action(db, principal, "delete", target)


async def export_slug(request: Request, services: ServicesDep) -> str:
    """The slug whose rows an export holds: the path's, else the default study's (404 for a
    slug that has neither a registry row nor data)."""
    slug = request.path_params.get("slug")
    if slug is None:
        return services.runtime.config_id

    def known() -> bool:
        with services.read_sessionmaker() as db:
            return service.study_known(db, slug)

    if not await run_in_threadpool(known):
        raise HTTPException(404, f"no study with id {slug[:100]!r}")
    return str(slug)


ExportSlugDep = Annotated[str, Depends(export_slug)]


def _export_route(table: str, fmt: Literal["csv", "json"]) -> None:
    def handler(
        services: ServicesDep,
        slug: ExportSlugDep,
        principal: AdminDep,
        include: IncludeQuery = None,
    ) -> StreamingResponse:
        return StreamingResponse(
            export.stream_table(services.read_sessionmaker, table, fmt, include == "pilot", slug),
            media_type=MEDIA[fmt],
            headers={"Content-Disposition": f'attachment; filename="{table}.{fmt}"'},
        )

    handler.__name__ = f"export_{table}_{fmt}"
    handler.__doc__ = (
        f"Streamed export of {table} as {fmt.upper()} (one row per database row; pilot sessions "
        "only with ?include=pilot)."
    )
    study_router.add_api_route(
        f"/export/{table}.{fmt}", handler, methods=["GET"], name=handler.__name__
    )


for _table in export.TABLES:
    for _fmt in ("csv", "json"):
        _export_route(_table, _fmt)  # type: ignore[arg-type]


@study_router.get("/export/bundle.zip")
def export_bundle(
    request: Request,
    services: ServicesDep,
    runtime: RuntimeDep,
    principal: AdminDep,
    include: IncludeQuery = None,
) -> StreamingResponse:
    """The Psych-DS bundle: every table per study, dataset_description.json, codebook, configs,
    the server's analysis, manifest and SHA-256 per file (pilot sessions only with
    ?include=pilot). Under /api/admin/studies/{slug}: that study's rows alone."""
    stamp = utcnow().strftime("%Y%m%dT%H%M%SZ")
    only_slug = "slug" in request.path_params
    return StreamingResponse(
        export.stream_bundle(
            services.read_sessionmaker, runtime, include == "pilot", only_slug=only_slug
        ),
        media_type="application/zip",
        headers={"Content-Disposition": f'attachment; filename="predictability-{stamp}.zip"'},
    )

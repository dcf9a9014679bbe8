"""/api/admin/studies/{slug}/solve and /api/admin/jobs/...: a study's text solved off the request
path as a job whose status, progress and result every worker reads from the database
(server/study/jobs.py; docs/studies.md, "Solve jobs"). Routes only: each calls one function."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response

from server.admin.auth import AdminDep
from server.admin.studies_service import config_error_body
from server.deps import ServicesDep
from server.gzipped import gzipped_response
from server.jsonbody import StrictJsonRoute
from server.study import jobs
from server.study.config import ConfigError

router = APIRouter(prefix="/api/admin", tags=["studies"], route_class=StrictJsonRoute)


@router.post("/studies/{slug}/solve", status_code=202)
def start_solve(slug: str, services: ServicesDep, principal: AdminDep) -> Any:
    """Solve the study's stored text as a job: 202 {job, status: "queued", progress: 0.0}; 200
    with the job's body when the same text is already queued, running or done; 404, 422 (too
    large), 429 (this process's queue is full)."""
    try:
        created, body = jobs.start_solve(
            services.sessionmaker, services.solve_runner, slug, services.settings.solve_max_cells
        )
    except ConfigError as e:
        return JSONResponse(config_error_body(e), status_code=422)
    headers = {"Location": f"/api/admin/jobs/{body['job']}"}
    return JSONResponse(body, status_code=202 if created else 200, headers=headers)


@router.get("/jobs/{job}")
def job_status(job: str, services: ServicesDep, principal: AdminDep) -> dict[str, Any]:
    """A solve job: status, progress (0..1), message, error, times, and its result's URL once
    done; a job whose server process died reads as failed."""
    return jobs.job_status(services.read_sessionmaker, services.sessionmaker, job)


@router.get("/jobs/{job}/result.json")
def job_result(job: str, request: Request, services: ServicesDep, principal: AdminDep) -> Response:
    """A done job's result: exactly preview.json's body for the text it solved; 409 until done
    (or when it failed), 404 for an unknown job. Sent as stored (Content-Encoding: gzip) to a
    client that accepts gzip, as every browser does; decompressed for one that does not."""
    packed = jobs.job_result(services.read_sessionmaker, services.sessionmaker, job)
    return gzipped_response(packed, request.headers.get("accept-encoding", ""))

"""/admin/studies pages (the studies list, the designer of one study) and the two API routes only
the designer needs: validate a text as one types, sample a trajectory of a stored study
(docs/admin.md "Studies and the designer"). Routes only: each parses, calls designer_service or
studies_service, and answers. The pages fetch everything else from the studies API."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request
from fastapi.responses import HTMLResponse, Response

from server.admin import designer_service, studies_service
from server.admin.auth import AdminDep
from server.deps import ReadDbDep, ServicesDep
from server.errors import NotFound
from server.jsonbody import StrictJsonRoute

pages = APIRouter(prefix="/admin/studies", tags=["admin pages"], include_in_schema=False)
api = APIRouter(prefix="/api/admin/studies", tags=["studies"], route_class=StrictJsonRoute)

# A maze's solved conditions, kept between two plays of a trajectory (keyed by content hash).
SOLUTIONS = designer_service.MazeSolutions()


@pages.get("", response_class=HTMLResponse)
def studies_page(request: Request, services: ServicesDep, principal: AdminDep) -> Response:
    """Every study with its status, participants, links and actions (static/admin/studies.js
    reads GET /api/admin/studies)."""
    return services.templates.TemplateResponse(
        request, "admin/studies.html", {"csrf_token": principal.csrf_token or ""}
    )


@pages.get("/{slug}", response_class=HTMLResponse)
def designer_page(
    request: Request, slug: str, db: ReadDbDep, services: ServicesDep, principal: AdminDep
) -> Response:
    """One study: its text (editable while a draft), the maze editor and the solver's preview
    (static/admin/designer.js)."""
    try:
        study = studies_service.study_detail(db, slug)
    except NotFound:  # the list, with a 404 that does not repeat the URL's text
        resp = services.templates.TemplateResponse(
            request,
            "admin/studies.html",
            {"csrf_token": principal.csrf_token or "", "missing": True},
        )
        resp.status_code = 404
        return resp
    editable = study["status"] == "draft" and not study["frozen"]
    return services.templates.TemplateResponse(
        request,
        "admin/designer.html",
        {"csrf_token": principal.csrf_token or "", "study": study, "editable": editable},
    )


@api.post("/validate")
def validate_config(body: designer_service.ValidateIn, principal: AdminDep) -> dict[str, Any]:
    """Check a config text as a save would (nothing stored, nothing solved): {"ok": true}, or
    {"ok": false, "message", "errors": [{"message", "line"}]} with the line of the text the
    loader's error names (null when it names none)."""
    return designer_service.validate(body)


@api.get("/{slug}/sample.json")
def sample_trajectory(
    slug: str,
    services: ServicesDep,
    principal: AdminDep,
    maze: Annotated[str, Query(min_length=1, max_length=100)],
    condition: Annotated[str, Query(min_length=1, max_length=100)],
    seed: Annotated[int, Query(ge=0, le=designer_service.MAX_SEED)],
) -> dict[str, Any]:
    """One trajectory of a condition on a maze of the stored study, sampled as a session's plan
    samples it: {"cells": [...], "actions": [...]} (404 for an unknown maze or condition)."""
    return designer_service.sample(
        services.read_sessionmaker, SOLUTIONS, slug, maze, condition, seed
    )


router = APIRouter()
router.include_router(pages)
router.include_router(api)

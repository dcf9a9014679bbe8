"""/api/admin/studies...: the studies of the server as data (docs/studies.md): make and replace a
draft, list, read, preview, open / pause / close, delete (admin session + CSRF, or bearer token).
Routes only: each parses, calls studies_service, and answers."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from fastapi.responses import JSONResponse, Response

from server.admin import studies_service as service
from server.admin.auth import AdminDep
from server.deps import DbDep, ReadDbDep, ServicesDep
from server.jsonbody import StrictJsonRoute
from server.study.config import ConfigError

router = APIRouter(prefix="/api/admin/studies", tags=["studies"], route_class=StrictJsonRoute)


@router.post("", status_code=201)
def create_study(body: service.StudyIn, db: DbDep, principal: AdminDep) -> Any:
    """A new draft from a config text: 201 {slug, status, version}; 422 {message, errors} for
    invalid text (the config loader's errors); 409 when the slug exists."""
    try:
        return service.create_study(db, principal.actor, body)
    except ConfigError as e:
        return JSONResponse(service.config_error_body(e), status_code=422)


@router.get("")
def list_studies(db: ReadDbDep, principal: AdminDep) -> dict[str, Any]:
    """Every study: slug, status, source, version, times, participants by status."""
    return service.list_studies(db)


@router.get("/{slug}")
def study_detail(slug: str, db: ReadDbDep, principal: AdminDep) -> dict[str, Any]:
    """One study with its config text, whether it is frozen, its cap and completed count."""
    return service.study_detail(db, slug)


@router.put("/{slug}")
def replace_study(slug: str, body: service.StudyIn, db: DbDep, principal: AdminDep) -> Any:
    """Replace a draft's text (409 once frozen or not a draft; 422 for invalid text, the old
    text kept)."""
    try:
        return service.replace_study(db, principal.actor, slug, body)
    except ConfigError as e:
        return JSONResponse(service.config_error_body(e), status_code=422)


@router.get("/{slug}/preview.json")
def study_preview(slug: str, services: ServicesDep, principal: AdminDep) -> dict[str, Any]:
    """Every maze x condition solved: epsilon-optimal cells (as `python -m solver policy
    --json`), err_p, steps, visit probabilities."""
    return service.study_preview(
        services.read_sessionmaker, slug, services.settings.solve_max_cells
    )


@router.post("/{slug}/duplicate", status_code=201)
def duplicate_study(
    slug: str, db: DbDep, principal: AdminDep, body: service.DuplicateIn | None = None
) -> Any:
    """Duplicate as draft: 201 {slug, status: "draft", version} with the same text under a new
    study.id (body {"slug": …}, else the next version: paper-v2 -> paper-v3); 409 if taken."""
    try:
        return service.duplicate_study(db, principal.actor, slug, body or service.DuplicateIn())
    except ConfigError as e:
        return JSONResponse(service.config_error_body(e), status_code=422)


@router.get("/{slug}/config.toml")
def study_config_file(slug: str, db: ReadDbDep, principal: AdminDep) -> Response:
    """The study's config text as a download."""
    name, text = service.config_download(db, slug)
    return Response(
        text,
        media_type="application/toml; charset=utf-8",
        headers={"Content-Disposition": f'attachment; filename="{name}"'},
    )


def _status_route(action: str) -> None:
    def handler(slug: str, db: DbDep, services: ServicesDep, principal: AdminDep) -> Any:
        if action == "open":
            # Solved before it opens: a condition ill-defined on one of its mazes is a 422
            # now, not an error for its first participant (who then finds it solved).
            try:
                services.served_check(slug)
            except ConfigError as e:
                return JSONResponse(service.config_error_body(e), status_code=422)
        return service.change_status(db, principal.actor, slug, action, services.study_statuses)

    handler.__name__ = f"{action}_study"
    handler.__doc__ = f"{action.capitalize()} the study: {{status}}; 409 for a change the status "
    handler.__doc__ += "rules do not allow (draft -> open <-> paused -> closed). Audited."
    router.add_api_route(f"/{{slug}}/{action}", handler, methods=["POST"], name=handler.__name__)


for _action in service.ACTIONS:
    _status_route(_action)


@router.delete("/{slug}")
def delete_study(slug: str, db: DbDep, principal: AdminDep) -> dict[str, Any]:
    """Delete a draft that has no participants (409 otherwise); audited."""
    return service.delete_study(db, principal.actor, slug)

"""/admin/sessions pages: the sessions list (filters, sort, pages; the state lives in the URL,
static/admin/sessions.js refreshes only the table body from /admin/sessions/rows) and one
participant's page (assignment, replay, questionnaires, final answers, actions)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, Response
from pydantic import ValidationError

from server.admin import participant_view, service, sessions
from server.admin.auth import AdminDep
from server.admin.forms import forget_outcome, form_outcome
from server.analysis.labels import order_label
from server.deps import ReadDbDep, RuntimeDep, ServicesDep

router = APIRouter()

FILTER_CHOICES: dict[str, list[tuple[str, str]]] = {
    "status": [
        ("", "any status"),
        ("in_progress", "in progress"),
        ("completed", "completed"),
        ("abandoned", "abandoned"),
        ("withdrawn", "withdrawn"),
    ],
    "pilot": [("exclude", "no pilots"), ("include", "with pilots"), ("only", "pilots only")],
    "excluded": [
        ("", "any exclusion"),
        ("included", "no rule excludes"),
        ("excluded", "excluded (any rule)"),
        ("manual", "excluded: manual"),
        ("reflex", "excluded: reflex"),
        ("hidden", "excluded: hidden page"),
        ("rt_outlier", "excluded: RT outlier"),
    ],
    "flag": [
        ("", "any flags"),
        ("any", "flagged"),
        ("none", "no flag"),
        ("rt_outlier", "flag: RT outlier"),
        ("reflex_run", "flag: reflex run"),
        ("blur", "flag: blur"),
    ],
    "per_page": [(str(n), f"{n} per page") for n in (25, 50, 100, 200)],
}
COLUMNS = [
    ("participant_id", "participant"),
    ("session_id", "session"),
    ("status", "status"),
    ("policy_order", "condition order"),
    ("progress", "progress"),
    ("started_at", "started"),
    ("last_seen_at", "last seen"),
    ("mean_rt_ms", "mean RT (ms)"),
    ("blur_count", "blurs"),
    (None, "flags"),
    (None, "excluded by"),
]


def _parse(request: Request) -> tuple[sessions.SessionQuery, str | None]:
    """The list's state from the URL; a bad parameter is an inline error over the default list."""
    try:
        return sessions.SessionQuery.model_validate(dict(request.query_params)), None
    except ValidationError as e:
        err = e.errors()[0]
        where = ".".join(str(p) for p in err["loc"]) or "query"
        return sessions.SessionQuery(), f"{where}: {err['msg'].removeprefix('Value error, ')}"


def _context(
    request: Request, db: Any, runtime: Any, principal: Any, services: Any
) -> dict[str, Any]:
    query, error = _parse(request)
    listing = sessions.list_sessions(db, runtime, query, services.analysis_cache)
    return {
        "listing": listing,
        "q": query,
        "error": error,
        "choices": FILTER_CHOICES,
        "columns": COLUMNS,
        "orders": [
            (o, order_label(o, service.condition_labels(runtime))) for o in listing["orders"]
        ],
        "csrf_token": principal.csrf_token or "",
    }


@router.get("/sessions", response_class=HTMLResponse)
def sessions_page(
    request: Request, db: ReadDbDep, runtime: RuntimeDep, services: ServicesDep, principal: AdminDep
) -> Response:
    """Every session, filtered (status, pilot, exclusion rule, start date, condition order,
    quality flags, an id), sorted and paged; the URL holds the state."""
    return services.templates.TemplateResponse(
        request, "admin/sessions.html", _context(request, db, runtime, principal, services)
    )


@router.get("/sessions/rows", response_class=HTMLResponse)
def sessions_rows(
    request: Request, db: ReadDbDep, runtime: RuntimeDep, services: ServicesDep, principal: AdminDep
) -> Response:
    """The sessions list's table body, pager and counts as an HTML fragment (the refresh)."""
    return services.templates.TemplateResponse(
        request, "admin/_session_fragment.html", _context(request, db, runtime, principal, services)
    )


@router.get("/sessions/{session_id}", response_class=HTMLResponse)
def participant_page(
    request: Request,
    session_id: str,
    db: ReadDbDep,
    runtime: RuntimeDep,
    services: ServicesDep,
    principal: AdminDep,
) -> Response:
    """One participant's session: assignment, each trajectory replayed step by step
    (static/admin/replay.js reads /api/admin/sessions/{id}.json), questionnaires, final
    answers, exclusion status, withdraw and exclude forms."""
    detail = participant_view.session_detail(db, runtime, session_id[:64], services.analysis_cache)
    context = {
        "s": detail,
        "wanted": session_id[:64],
        "csrf_token": principal.csrf_token or "",
        **form_outcome(request, services),
    }
    resp = services.templates.TemplateResponse(request, "admin/participant.html", context)
    if detail is None:
        resp.status_code = 404
    return forget_outcome(request, resp)

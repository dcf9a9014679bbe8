"""GET /: entry by participant / Prolific ids, session cookie, the page shell."""

from __future__ import annotations

import html
import re

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, Response

from server.deps import RuntimeDep, ServicesDep
from server.errors import FieldError, StoreError
from server.participant.entry import EntryIds, enter
from server.participant.routes import COOKIE_NAME, submit_orm

router = APIRouter(tags=["pages"])

COOKIE_MAX_AGE_S = 14 * 24 * 3600  # survives a browser restart; resume by id covers the rest
_ID_RE = re.compile(r"^[A-Za-z0-9_.@:+\-]{1,200}$")


def _query_id(request: Request, name: str) -> str | None:
    value = request.query_params.get(name)
    if value is None or value == "":
        return None
    if not _ID_RE.match(value):
        raise FieldError(name, "letters, digits and _ . @ : + - only, at most 200 characters")
    return value


def _message_page(status: int, message: str) -> HTMLResponse:
    body = (
        f'<!doctype html><html lang="en"><head><meta charset="utf-8"><title>Study</title>'
        f"</head><body><main><p>{html.escape(message)}</p></main></body></html>"
    )
    return HTMLResponse(body, status_code=status, headers={"Cache-Control": "no-store"})


@router.get("/", response_class=HTMLResponse)
async def entry(request: Request, runtime: RuntimeDep, services: ServicesDep) -> Response:
    """Create or resume the session of ?participant= / PROLIFIC_PID and serve the study page.

    Entry writes (a new session and its trajectories, or last_seen_at), so the writer runs it."""
    cookie = request.cookies.get(COOKIE_NAME)
    try:
        participant = _query_id(request, "participant")
        prolific_pid = _query_id(request, "PROLIFIC_PID")
        ids = EntryIds(
            external_id=participant or prolific_pid,
            prolific_pid=prolific_pid,
            prolific_study_id=_query_id(request, "STUDY_ID"),
            prolific_session_id=_query_id(request, "SESSION_ID"),
            user_agent=request.headers.get("user-agent"),
        )
        token = await submit_orm(services, lambda db: enter(db, runtime, ids, cookie)[1])
    except StoreError as e:
        return _message_page(e.status_code if e.status_code != 422 else 400, e.message)
    response = services.templates.TemplateResponse(
        request,
        "study.html",
        {"title": runtime.config.study.title, "asset_version": services.asset_version},
        headers={"Cache-Control": "no-store"},
    )
    if token is not None:
        response.set_cookie(
            COOKIE_NAME,
            token,
            max_age=COOKIE_MAX_AGE_S,
            path="/",
            httponly=True,
            samesite="lax",
            secure=request.url.scheme == "https",
        )
    return response

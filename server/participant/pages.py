"""GET /: entry by participant / Prolific ids (and pilot links), the session cookie or a
pre-consent entry token, the page shell; the favicon."""

from __future__ import annotations

import html
import re

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import FileResponse, HTMLResponse, Response
from starlette.concurrency import run_in_threadpool

from server.deps import ServicesDep
from server.errors import FieldError, StoreError
from server.participant import availability
from server.participant.entry import EntryIds, has_session, resume
from server.participant.links import ENTRY_MAX_AGE_S, LinkRefused
from server.participant.routes import client_address, set_session_cookie, submit_orm
from server.participant.scope import Scope, get_scope

router = APIRouter(tags=["pages"])

_ID_RE = re.compile(r"^[A-Za-z0-9_.@:+\-]{1,200}$")
_PILOT_TOKEN_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,400}$")


def _query_id(request: Request, name: str) -> str | None:
    value = request.query_params.get(name)
    if value is None or value == "":
        return None
    if not _ID_RE.match(value):
        raise FieldError(name, "letters, digits and _ . @ : + - only, at most 200 characters")
    return value


def _message_page(
    status: int, message: str, headers: dict[str, str] | None = None, refresh_s: int | None = None
) -> HTMLResponse:
    refresh = f'<meta http-equiv="refresh" content="{refresh_s}">' if refresh_s else ""
    body = (
        f'<!doctype html><html lang="en"><head><meta charset="utf-8">{refresh}'
        '<link rel="icon" href="/favicon.ico"><title>Study</title>'
        f"</head><body><main><p>{html.escape(message)}</p></main></body></html>"
    )
    return HTMLResponse(
        body, status_code=status, headers={"Cache-Control": "no-store", **(headers or {})}
    )


def _unavailable_page(message: str, redirect: str) -> HTMLResponse:
    """The polite page of a paused or closed study (200: nothing is wrong with the visit), with
    the study's unavailable_redirect as a link when it has one."""
    link = ""
    if redirect:
        link = f'<p><a href="{html.escape(redirect)}">Continue</a></p>'
    body = (
        '<!doctype html><html lang="en"><head><meta charset="utf-8">'
        '<link rel="icon" href="/favicon.ico"><title>Study</title>'
        f"</head><body><main><p>{html.escape(message)}</p>{link}</main></body></html>"
    )
    return HTMLResponse(body, headers={"Cache-Control": "no-store"})


def _entry_ids(request: Request, services: ServicesDep, scope: Scope) -> EntryIds:
    """The link's ids; a pilot link's token checked (403 page if forged or expired)."""
    participant = _query_id(request, "participant")
    prolific_pid = _query_id(request, "PROLIFIC_PID")
    external_id = participant or prolific_pid
    if external_id is None and scope.runtime.config.study.require_participant_id:
        raise FieldError("participant", "this study needs a participant id in the link")
    pilot_token = request.query_params.get("pilot")
    if pilot_token is not None:
        if not _PILOT_TOKEN_RE.match(pilot_token):
            raise LinkRefused(expired=False)
        max_age = int(services.settings.pilot_link_days * 86400)
        services.links.check_pilot(pilot_token, external_id, max_age, study=scope.slug)
    return EntryIds(
        external_id=external_id,
        prolific_pid=prolific_pid,
        prolific_study_id=_query_id(request, "STUDY_ID"),
        prolific_session_id=_query_id(request, "SESSION_ID"),
        user_agent=request.headers.get("user-agent"),
        pilot=pilot_token is not None,
    )


@router.get("/", response_class=HTMLResponse)
async def entry(request: Request, services: ServicesDep) -> Response:
    """Resume the session of the cookie or of ?participant= / PROLIFIC_PID, else hand out an
    entry token (nothing stored before consent), and serve the study page."""
    address = client_address(request)
    if not services.entry_limiter.allow("entry", address):
        wait = services.entry_limiter.retry_after("entry", address)
        return _message_page(
            429,
            f"Many people are opening the study right now. This page tries again by itself in "
            f"{wait} seconds; please keep it open.",
            headers={"Retry-After": str(wait)},
            refresh_s=wait,
        )
    try:
        scope = await get_scope(request, services)
    except HTTPException as e:
        if e.status_code == 404:
            return _message_page(
                404, "There is no such study. Please check the link you were given."
            )
        return _message_page(e.status_code, "This study cannot be opened right now.")
    runtime = scope.runtime
    cookie = request.cookies.get(scope.session_cookie)
    try:
        ids = _entry_ids(request, services, scope)
        resumed, token = False, None
        # An anonymous first visit touches no database at all (the entry flood's case).
        if cookie or ids.external_id:

            def look() -> bool:
                with services.read_sessionmaker() as db:
                    return has_session(db, runtime, ids, cookie)

            if await run_in_threadpool(look):
                resumed, token = await submit_orm(
                    services, lambda db: resume(db, runtime, ids, cookie)
                )
    except LinkRefused as e:
        if e.expired:
            return _message_page(403, "This pilot link has expired. Create a new one.")
        return _message_page(403, "This pilot link is not valid.")
    except StoreError as e:
        return _message_page(e.status_code if e.status_code != 422 else 400, e.message)
    # A pilot link (the researcher's own run) passes; a participant with a session finishes.
    refusal = None
    if not resumed and not ids.pilot:
        refusal = await availability.refusal(services, runtime.config_id)
    if refusal:
        return _unavailable_page(refusal, runtime.config.study.unavailable_redirect)
    response = services.templates.TemplateResponse(
        request,
        "study.html",
        {
            "title": runtime.config.study.title,
            "asset_version": services.asset_version,
            "base": scope.base,
        },
        headers={"Cache-Control": "no-store"},
    )
    secure = request.url.scheme == "https"
    if resumed:
        if token is not None:
            set_session_cookie(response, request, scope, token)
        response.delete_cookie(scope.entry_cookie, path=scope.cookie_path)
    else:
        ticket = services.links.new_ticket(
            ids.external_id,
            prolific_pid=ids.prolific_pid,
            prolific_study_id=ids.prolific_study_id,
            prolific_session_id=ids.prolific_session_id,
            pilot=ids.pilot,
            study=scope.slug,
        )
        response.set_cookie(
            scope.entry_cookie, services.links.entry_token(ticket), max_age=ENTRY_MAX_AGE_S,
            path=scope.cookie_path, httponly=True, samesite="lax", secure=secure,
        )  # fmt: skip
        if cookie:
            response.delete_cookie(scope.session_cookie, path=scope.cookie_path)
    return response


@router.get("/favicon.ico", include_in_schema=False)
async def favicon(services: ServicesDep) -> Response:
    """The study's icon (a browser asks for it on every page; a 404 is a console error)."""
    path = services.settings.static_dir / "favicon.svg"
    cache = {"Cache-Control": "max-age=86400"}
    return FileResponse(path, media_type="image/svg+xml", headers=cache)

"""/admin pages: login, logout, the dashboard, find-a-session, and the forms (withdraw, delete,
exclude/include) that go back to the page they came from with the error shown beside the form
(templates/admin/). The sessions and participant pages are session_pages.py, the analysis page
analysis_page.py; their routers are included here.

No page prints text taken from its URL: the login page's `?error=` is a key into LOGIN_MESSAGES,
and a form's outcome comes back in a signed, short-lived cookie (forms.py).
"""

from __future__ import annotations

import hmac
import secrets
from functools import partial
from typing import Annotated, Literal
from urllib.parse import quote, urlencode

from fastapi import APIRouter, Form, HTTPException, Query, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from pydantic import ValidationError

from server.admin import analysis_page, auth, service, session_pages, store
from server.admin.auth import AdminDep
from server.admin.forms import ReturnTo, back, forget_outcome, form_outcome
from server.deps import DbDep, ReadDbDep, RuntimeDep, ServicesDep

router = APIRouter(prefix="/admin", tags=["admin pages"], include_in_schema=False)
router.include_router(session_pages.router)
router.include_router(analysis_page.router)

# Routes that anonymous visitors must reach; the protection test exempts exactly these.
PUBLIC_ROUTES = frozenset({("GET", "/admin/login"), ("POST", "/admin/login")})

LOGIN_MESSAGES = {"wrong_password": "Wrong password."}


@router.get("/login", response_class=HTMLResponse)
def login_page(request: Request, services: ServicesDep, error: str | None = None) -> Response:
    """The login form (a double-submit token protects the form against login CSRF); `error` is
    a key of LOGIN_MESSAGES, never text to print."""
    token = secrets.token_urlsafe(24)
    message = LOGIN_MESSAGES.get(error) if error else None
    resp = services.templates.TemplateResponse(
        request, "admin/login.html", {"login_token": token, "error": message}
    )
    resp.set_cookie(
        auth.LOGIN_COOKIE,
        token,
        max_age=3600,
        httponly=True,
        samesite="strict",
        secure=auth.is_https(request),
        path="/admin",
    )
    return resp


@router.post("/login")
def login(
    request: Request,
    db: DbDep,
    services: ServicesDep,
    password: Annotated[str, Form(max_length=1000)],
    login_token: Annotated[str, Form(max_length=200)] = "",
) -> Response:
    """Check the password (throttled per address), start a new session, set the cookie."""
    throttle = services.login_throttle
    address = auth.client_address(request)
    cookie = request.cookies.get(auth.LOGIN_COOKIE, "")
    # One attempt at a time per process: parallel guesses cannot all pass the check before
    # the first failure is counted (the count itself is shared by every worker).
    with throttle.serial:
        if not throttle.allowed(address):
            retry = throttle.retry_after(address)
            raise HTTPException(
                429,
                f"too many failed logins; retry in {retry} s",
                headers={"Retry-After": str(retry)},
            )
        if not cookie or not login_token or not hmac.compare_digest(cookie, login_token):
            raise HTTPException(403, "login form expired: reload the login page")
        if not auth.verify_password(db, services.settings, password):
            db.commit()  # ends this session's write transaction: the throttle writes on its own
            throttle.failed(address)
            store.add_audit(db, f"address:{address}"[:100], "login_failed")
            db.commit()
            resp = login_page(request, services, error="wrong_password")
            resp.status_code = 401
            return resp
    token, row = auth.start_session(db, request)
    store.add_audit(db, f"admin-session:{row.id}", "login", detail=f"from {address}")
    db.commit()
    resp = RedirectResponse("/admin", status_code=303)
    auth.set_session_cookie(resp, request, token)
    resp.delete_cookie(auth.LOGIN_COOKIE, path="/admin")
    return resp


@router.post("/logout")
def logout(request: Request, db: DbDep, principal: AdminDep) -> Response:
    """Revoke the session (its cookie no longer works anywhere) and clear the cookie."""
    auth.end_session(db, principal)
    resp = RedirectResponse("/admin/login", status_code=303)
    auth.clear_session_cookie(resp, request)
    return resp


def dashboard_urls(slug: str | None) -> dict[str, str]:
    """Where a dashboard's page, live parts and API are: the default study's under /admin, a
    study's under /admin/studies/{slug}/ (its API under /api/admin/studies/{slug})."""
    if slug is None:
        return {"page_url": "/admin", "live_url": "/admin/live", "api_base": "/api/admin"}
    return {
        "page_url": f"/admin/studies/{slug}/dashboard",
        "live_url": f"/admin/studies/{slug}/live",
        "api_base": f"/api/admin/studies/{slug}",
    }


@router.get("", response_class=HTMLResponse)
@router.get("/studies/{slug}/dashboard", response_class=HTMLResponse)
def dashboard(
    request: Request,
    db: ReadDbDep,
    services: ServicesDep,
    principal: AdminDep,  # before the study: anonymous requests learn no slug
    runtime: RuntimeDep,
    include: Annotated[service.Include | None, Query()] = None,
) -> Response:
    """The study at a glance: target and progress, completions over time, totals per status and
    policy order, the latest sessions (static/admin/dashboard.js refreshes /admin/live); the
    default study's at /admin, any study's at /admin/studies/{slug}/dashboard."""
    data = service.dashboard_data(db, runtime, include == "pilot")
    page = services.templates.TemplateResponse(
        request,
        "admin/dashboard.html",
        {
            "data": data,
            "study": runtime,
            "csrf_token": principal.csrf_token or "",
            "audit": service.audit_rows(db, 20),
            **dashboard_urls(request.path_params.get("slug")),
            **form_outcome(request, services),
        },
    )
    return forget_outcome(request, page)


@router.get("/live", response_class=HTMLResponse)
@router.get("/studies/{slug}/live", response_class=HTMLResponse)
def dashboard_live(
    request: Request,
    db: ReadDbDep,
    services: ServicesDep,
    principal: AdminDep,  # before the study: anonymous requests learn no slug
    runtime: RuntimeDep,
    include: Annotated[service.Include | None, Query()] = None,
) -> Response:
    """The dashboard's live parts as an HTML fragment: the page swaps in only what changed."""
    data = service.dashboard_data(db, runtime, include == "pilot")
    return services.templates.TemplateResponse(
        request,
        "admin/_dashboard_live.html",
        {"data": data, **dashboard_urls(request.path_params.get("slug"))},
    )


@router.get("/find")
def find_session(
    request: Request,
    db: ReadDbDep,
    services: ServicesDep,
    principal: AdminDep,
    id: Annotated[str, Query(max_length=200)] = "",
) -> Response:
    """Go to a session by session, participant or Prolific id: its page when exactly one session
    matches, the sessions list when several do, else back to the dashboard's form with the
    error."""
    wanted = id.strip()
    if not wanted:
        return back(
            request,
            services,
            "dashboard",
            "",
            "find",
            error="give a session, participant or Prolific id",
        )
    found = (
        store.find_sessions(db, session_id=wanted)
        or store.find_sessions(db, participant_id=wanted)
        or store.find_sessions(db, prolific_pid=wanted)
    )
    if not found:
        return back(
            request,
            services,
            "dashboard",
            "",
            "find",
            error=f"no session or participant with id {wanted!r}",
        )
    if len(found) == 1:
        return RedirectResponse(f"/admin/sessions/{quote(found[0].public_id, safe='')}", 303)
    return RedirectResponse(f"/admin/sessions?{urlencode({'q': wanted, 'pilot': 'include'})}", 303)


@router.post("/exclusions")
def exclusion_action(
    request: Request,
    db: DbDep,
    services: ServicesDep,
    principal: AdminDep,
    action: Annotated[str, Form(max_length=10)],
    session_id: Annotated[str, Form(max_length=64)] = "",
    reason: Annotated[str, Form(max_length=500)] = "",
    return_to: Annotated[ReturnTo, Form()] = "dashboard",
) -> Response:
    """Exclude or include a session from a form (CSRF-checked); back to its page with a message,
    or the error shown beside the form."""
    reply = partial(back, request, services, return_to, session_id.strip(), "exclusions")
    if action not in ("exclude", "include"):
        return reply(error="unknown action")
    act: Literal["exclude", "include"] = "exclude" if action == "exclude" else "include"
    try:
        target = service.ExclusionTarget(session_id=session_id, reason=reason)
        result = service.set_manual_exclusion(db, principal, act, target)
    except ValidationError:
        return reply(error="give the session id and a reason")
    except HTTPException as e:
        return reply(error=str(e.detail))
    return reply(message=f"{action}: session {result['session_id']} ({result['reason']})")


@router.post("/participants/{action}")
def participant_action(
    request: Request,
    action: str,
    db: DbDep,
    services: ServicesDep,
    principal: AdminDep,
    target_kind: Annotated[str, Form(max_length=20)],
    target_id: Annotated[str, Form(max_length=200)] = "",
    confirm: Annotated[str, Form(max_length=10)] = "",
    reason: Annotated[str, Form(max_length=500)] = "",
    return_to: Annotated[ReturnTo, Form()] = "dashboard",
) -> Response:
    """Withdraw or delete from a form (CSRF-checked); back to its page with a message, or the
    error beside the form (a mistyped id never leaves the page for a raw error)."""
    if action not in ("withdraw", "delete"):
        raise HTTPException(404, "unknown action")
    wanted = target_id.strip()
    sid = wanted if target_kind == "session_id" else ""
    reply = partial(back, request, services, return_to, sid, action)
    if target_kind not in ("session_id", "participant_id", "prolific_pid"):
        return reply(error="choose which kind of id this is")
    if not wanted:
        return reply(error="give the id")
    if action == "delete" and confirm != "yes":
        return reply(error="deleting needs the confirmation box ticked")
    target = service.Target(**{target_kind: wanted}, reason=reason or None)
    try:
        result = service.apply_action(db, principal, action, target)
    except HTTPException as e:
        kind = target_kind.replace("_", " ").replace("pid", "id")
        detail = f"no session with {kind} {wanted!r}" if e.status_code == 404 else str(e.detail)
        return reply(error=detail)
    n = len(result.get("withdrawn", result.get("deleted_sessions", [])))
    if action == "delete":  # the session's page is gone with it
        return back(
            request, services, "dashboard", sid, action, message=f"{action}: {n} session(s)"
        )
    return reply(message=f"{action}: {n} session(s)")

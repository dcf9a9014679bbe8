"""/admin pages: login, logout, dashboard, analysis, withdraw/delete forms (templates/admin/).

No page prints text taken from its URL: the login page's `?error=` is a key into LOGIN_MESSAGES,
and the dashboard's message after a form comes in a signed, short-lived cookie (a flash) that
only this server can have written.
"""

from __future__ import annotations

import hmac
import secrets
from typing import Annotated, Literal
from urllib.parse import urlencode

from fastapi import APIRouter, Form, HTTPException, Query, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from itsdangerous import BadSignature, URLSafeTimedSerializer
from pydantic import ValidationError

from server.admin import auth, service, store
from server.admin.auth import AdminDep
from server.analysis.charts import questionnaire_chart
from server.analysis.heatmaps import KINDS, render_heatmap
from server.deps import DbDep, ReadDbDep, RuntimeDep, ServicesDep

router = APIRouter(prefix="/admin", tags=["admin pages"], include_in_schema=False)

# Routes that anonymous visitors must reach; the protection test exempts exactly these.
PUBLIC_ROUTES = frozenset({("GET", "/admin/login"), ("POST", "/admin/login")})

LOGIN_MESSAGES = {"wrong_password": "Wrong password."}
FLASH_COOKIE = "pl_admin_flash"
FLASH_MAX_AGE_S = 60

POLICY_LABELS = {"mdp_s": "π1 MDP-s (A)", "mdp_b": "π2 MDP-b (B)", "pred_action": "π3 pOAMDP (C)"}


def _flash_signer(services: ServicesDep) -> URLSafeTimedSerializer:
    secret = services.settings.secret_key
    assert secret is not None  # Settings fills it in
    return URLSafeTimedSerializer(secret.get_secret_value(), salt="admin-flash")


FlashKind = Literal["message", "error"]


def _set_flash(
    response: Response,
    request: Request,
    services: ServicesDep,
    text: str,
    kind: FlashKind = "message",
) -> None:
    response.set_cookie(
        FLASH_COOKIE,
        _flash_signer(services).dumps({"kind": kind, "text": text}),
        max_age=FLASH_MAX_AGE_S,
        httponly=True,
        samesite="strict",
        secure=auth.is_https(request),
        path="/admin",
    )


def _take_flash(request: Request, services: ServicesDep) -> dict[str, str]:
    """{"message": text} or {"error": text} from the flash cookie, else {}."""
    raw = request.cookies.get(FLASH_COOKIE)
    if not raw:
        return {}
    try:
        flash = _flash_signer(services).loads(raw, max_age=FLASH_MAX_AGE_S)
    except BadSignature:  # forged, or older than a minute
        return {}
    if not isinstance(flash, dict) or flash.get("kind") not in ("message", "error"):
        return {}
    return {str(flash["kind"]): str(flash.get("text", ""))}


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


@router.get("", response_class=HTMLResponse)
def dashboard(
    request: Request,
    db: ReadDbDep,
    services: ServicesDep,
    principal: AdminDep,
    include: Annotated[service.Include | None, Query()] = None,
) -> Response:
    """Studies and participants, live (static/admin/dashboard.js polls /api/admin/status.json)."""
    data = service.status_data(db, services.runtime, None, include == "pilot")
    flash = _take_flash(request, services)
    resp = services.templates.TemplateResponse(
        request,
        "admin/dashboard.html",
        {
            "data": data,
            "csrf_token": principal.csrf_token or "",
            "audit": store.recent_audit(db, 20),
            "message": flash.get("message"),
            "error": flash.get("error"),
        },
    )
    if FLASH_COOKIE in request.cookies:
        resp.delete_cookie(FLASH_COOKIE, path="/admin")
    return resp


@router.post("/exclusions")
def exclusion_action(
    request: Request,
    db: DbDep,
    services: ServicesDep,
    principal: AdminDep,
    action: Annotated[str, Form(max_length=10)],
    session_id: Annotated[str, Form(max_length=64)] = "",
    reason: Annotated[str, Form(max_length=500)] = "",
) -> Response:
    """Exclude or include a session from the dashboard form (CSRF-checked); back to the
    dashboard with a message, or the error shown beside the form (both in the flash cookie)."""
    resp = RedirectResponse("/admin#exclusions", status_code=303)
    if action not in ("exclude", "include"):
        _set_flash(resp, request, services, "unknown action", "error")
        return resp
    act: Literal["exclude", "include"] = "exclude" if action == "exclude" else "include"
    try:
        target = service.ExclusionTarget(session_id=session_id, reason=reason)
        result = service.set_manual_exclusion(db, principal, act, target)
    except ValidationError:
        _set_flash(resp, request, services, "give the session id and a reason", "error")
        return resp
    except HTTPException as e:
        _set_flash(resp, request, services, str(e.detail), "error")
        return resp
    msg = f"{action}: session {result['session_id']} ({result['reason']})"
    _set_flash(resp, request, services, msg)
    return resp


@router.post("/participants/{action}")
def participant_action(
    request: Request,
    action: str,
    db: DbDep,
    services: ServicesDep,
    principal: AdminDep,
    target_kind: Annotated[str, Form(max_length=20)],
    target_id: Annotated[str, Form(min_length=1, max_length=200)],
    confirm: Annotated[str, Form(max_length=10)] = "",
    reason: Annotated[str, Form(max_length=500)] = "",
) -> Response:
    """Withdraw or delete from the dashboard form (CSRF-checked); redirects back with a message."""
    if action not in ("withdraw", "delete"):
        raise HTTPException(404, "unknown action")
    if target_kind not in ("session_id", "participant_id", "prolific_pid"):
        raise HTTPException(422, "target_kind: session_id, participant_id or prolific_pid")
    if action == "delete" and confirm != "yes":
        raise HTTPException(422, "deleting needs the confirmation box ticked")
    target = service.Target(**{target_kind: target_id.strip()}, reason=reason or None)
    result = service.apply_action(db, principal, action, target)
    n = len(result.get("withdrawn", result.get("deleted_sessions", [])))
    resp = RedirectResponse("/admin", status_code=303)
    _set_flash(resp, request, services, f"{action}: {n} session(s)")
    return resp


@router.get("/analysis", response_class=HTMLResponse)
def analysis_page(
    request: Request,
    db: ReadDbDep,
    runtime: RuntimeDep,
    services: ServicesDep,
    principal: AdminDep,
    query: Annotated[service.AnalysisQuery, Query()],
) -> Response:
    """Exclusion rules (switchable), Table 1, heatmaps (error, RT, reflex, model error),
    questionnaire chart, ranking tables."""
    options = service.analysis_options(runtime, query)
    result = service.run_analysis(db, runtime, options, services.analysis_cache)
    layouts = result["layouts"]
    heatmaps = []
    for hm in result["heatmaps"]:
        rows = layouts.get(hm["maze"], [])
        svgs = [
            render_heatmap(rows, hm, kind, title=f"{hm['maze']} {hm['policy']}: {KINDS[kind][1]}")
            for kind in ("error", "model", "rt", "reflex")
        ]
        heatmaps.append(
            {
                "maze": hm["maze"],
                "policy": hm["policy"],
                "participants": hm["participants"],
                "svgs": svgs,
            }
        )
    return services.templates.TemplateResponse(
        request,
        "admin/analysis.html",
        {
            "result": result,
            "options": options,
            "labels": POLICY_LABELS,
            "heatmaps": heatmaps,
            "chart": questionnaire_chart(result["questionnaire"]),
            "query_string": urlencode(
                {
                    k: str(v).lower() if isinstance(v, bool) else v
                    for k, v in query.model_dump(exclude_none=True).items()
                }
            ),
            "csrf_token": principal.csrf_token or "",
        },
    )

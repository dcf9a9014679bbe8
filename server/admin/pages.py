"""/admin pages: login, logout, dashboard, analysis, withdraw/delete forms (templates/admin/)."""

from __future__ import annotations

import hmac
import secrets
from typing import Annotated, Literal
from urllib.parse import quote, urlencode

from fastapi import APIRouter, Form, HTTPException, Query, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from pydantic import ValidationError

from server.admin import auth, service, store
from server.admin.auth import AdminDep
from server.analysis.charts import questionnaire_chart
from server.analysis.heatmaps import KINDS, render_heatmap
from server.deps import DbDep, ReadDbDep, RuntimeDep, ServicesDep

router = APIRouter(prefix="/admin", tags=["admin pages"], include_in_schema=False)

# Routes that anonymous visitors must reach; the protection test exempts exactly these.
PUBLIC_ROUTES = frozenset({("GET", "/admin/login"), ("POST", "/admin/login")})


@router.get("/login", response_class=HTMLResponse)
def login_page(request: Request, services: ServicesDep, error: str | None = None) -> Response:
    """The login form (a double-submit token protects the form against login CSRF)."""
    token = secrets.token_urlsafe(24)
    resp = services.templates.TemplateResponse(
        request, "admin/login.html", {"login_token": token, "error": error}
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
    if not throttle.allowed(address):
        retry = throttle.retry_after(address)
        raise HTTPException(
            429, f"too many failed logins; retry in {retry} s", headers={"Retry-After": str(retry)}
        )
    cookie = request.cookies.get(auth.LOGIN_COOKIE, "")
    if not cookie or not login_token or not hmac.compare_digest(cookie, login_token):
        raise HTTPException(403, "login form expired: reload the login page")
    if not auth.verify_password(db, services.settings, password):
        throttle.failed(address)
        store.add_audit(db, f"address:{address}"[:100], "login_failed")
        db.commit()
        resp = login_page(request, services, error="Wrong password.")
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
    return services.templates.TemplateResponse(
        request,
        "admin/dashboard.html",
        {
            "data": data,
            "csrf_token": principal.csrf_token or "",
            "audit": store.recent_audit(db, 20),
            "message": request.query_params.get("message"),
            "error": request.query_params.get("error"),
        },
    )


@router.post("/exclusions")
def exclusion_action(
    db: DbDep,
    principal: AdminDep,
    action: Annotated[str, Form(max_length=10)],
    session_id: Annotated[str, Form(max_length=64)] = "",
    reason: Annotated[str, Form(max_length=500)] = "",
) -> Response:
    """Exclude or include a session from the dashboard form (CSRF-checked); back to the
    dashboard with a message, or the error shown beside the form."""
    back = "/admin?{}={}#exclusions"
    if action not in ("exclude", "include"):
        return RedirectResponse(back.format("error", quote("unknown action")), status_code=303)
    act: Literal["exclude", "include"] = "exclude" if action == "exclude" else "include"
    try:
        target = service.ExclusionTarget(session_id=session_id, reason=reason)
        result = service.set_manual_exclusion(db, principal, act, target)
    except ValidationError:
        msg = "give the session id and a reason"
        return RedirectResponse(back.format("error", quote(msg)), status_code=303)
    except HTTPException as e:
        return RedirectResponse(back.format("error", quote(str(e.detail))), status_code=303)
    msg = f"{action}: session {result['session_id']} ({result['reason']})"
    return RedirectResponse(back.format("message", quote(msg)), status_code=303)


@router.post("/participants/{action}")
def participant_action(
    request: Request,
    action: str,
    db: DbDep,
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
    return RedirectResponse(f"/admin?message={quote(f'{action}: {n} session(s)')}", status_code=303)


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
    # The study's conditions with their labels and the rankings' letters (MDP-s (A), ...).
    letters = result["rankings"]["anticipation"].get("letters", {})
    labels = {
        c["name"]: f"{c['label']} ({letters[c['name']]})" if c["name"] in letters else c["label"]
        for c in result["design"]["conditions"]
    }
    heatmaps = []
    for hm in result["heatmaps"]:
        rows = layouts.get(hm["maze"], [])
        tank = f", tank {hm['tank']}" if hm.get("tank") else ""
        what = f"{hm['maze']} {hm.get('label', hm['policy'])}{tank}"
        svgs = [
            render_heatmap(rows, hm, kind, title=f"{what}: {KINDS[kind][1]}")
            for kind in ("error", "model", "rt", "reflex")
        ]
        heatmaps.append(
            {
                "maze": hm["maze"] + (f" (tank {hm['tank']})" if hm.get("tank") else ""),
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
            "labels": labels,
            "heatmaps": heatmaps,
            "chart": questionnaire_chart(
                result["questionnaire"],
                items=result["design"]["items"]
                or list(dict.fromkeys(q["item"] for q in result["questionnaire"])),
                policies=[c["name"] for c in result["design"]["conditions"]],
                labels={c["name"]: c["label"] for c in result["design"]["conditions"]},
            ),
            "query_string": urlencode(
                {
                    k: str(v).lower() if isinstance(v, bool) else v
                    for k, v in query.model_dump(exclude_none=True).items()
                }
            ),
            "csrf_token": principal.csrf_token or "",
        },
    )

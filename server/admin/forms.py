"""The admin forms' way back: a POST answers 303 to the page it came from, and the outcome (the
error shown beside its form, or a message) travels in a signed, short-lived cookie (a flash), so
no form ever leaves the page for a raw JSON error and no page prints text taken from its URL."""

from __future__ import annotations

from typing import Literal
from urllib.parse import quote

from fastapi import Request
from fastapi.responses import RedirectResponse, Response
from itsdangerous import BadSignature, URLSafeTimedSerializer

from server.admin import auth
from server.deps import Services

ReturnTo = Literal["dashboard", "session"]
FORMS = frozenset({"exclusions", "withdraw", "delete", "find"})
FLASH_COOKIE = "pl_admin_flash"
FLASH_MAX_AGE_S = 60


def _signer(services: Services) -> URLSafeTimedSerializer:
    secret = services.settings.secret_key
    assert secret is not None  # Settings fills it in
    return URLSafeTimedSerializer(secret.get_secret_value(), salt="admin-flash")


def back(
    request: Request,
    services: Services,
    return_to: str,
    session_id: str,
    form: str,
    *,
    error: str = "",
    message: str = "",
) -> RedirectResponse:
    """303 to the page the form came from, the outcome in the flash cookie: the error shows
    beside `form` (never a raw JSON page), a message on top. Only two targets: no open
    redirect."""
    if return_to == "session" and session_id:
        url = f"/admin/sessions/{quote(session_id, safe='')}"
    else:
        url = "/admin"
    response = RedirectResponse(f"{url}#{form}", status_code=303)
    outcome = {"form": form, "error": error} if error else {"form": form, "message": message}
    response.set_cookie(
        FLASH_COOKIE,
        _signer(services).dumps(outcome),
        max_age=FLASH_MAX_AGE_S,
        httponly=True,
        samesite="strict",
        secure=auth.is_https(request),
        path="/admin",
    )
    return response


def form_outcome(request: Request, services: Services) -> dict[str, str | None]:
    """The form/error/message of the latest back(), from the flash cookie; a forged or stale
    cookie (over a minute) reads as nothing."""
    empty: dict[str, str | None] = {"form": "exclusions", "error": None, "message": None}
    raw = request.cookies.get(FLASH_COOKIE)
    if not raw:
        return empty
    try:
        flash = _signer(services).loads(raw, max_age=FLASH_MAX_AGE_S)
    except BadSignature:
        return empty
    if not isinstance(flash, dict):
        return empty
    form = str(flash.get("form", ""))
    return {
        "form": form if form in FORMS else "exclusions",
        "error": str(flash["error"]) if flash.get("error") else None,
        "message": str(flash["message"]) if flash.get("message") else None,
    }


def forget_outcome(request: Request, response: Response) -> Response:
    """The page that showed the outcome drops the cookie, so a reload shows it no more."""
    if FLASH_COOKIE in request.cookies:
        response.delete_cookie(FLASH_COOKIE, path="/admin")
    return response

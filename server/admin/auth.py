"""Admin access: argon2 password, server-side sessions, CSRF tokens, login throttle, bearer token.

- The password (APP_ADMIN_PASSWORD, or one generated at the first start and logged once) is kept
  only as an argon2 hash in `admin_credentials`.
- A login creates a new random token (rotation; the session presented at login, if any, is
  revoked). The cookie holds the token, the database its SHA-256. HttpOnly, SameSite=Strict,
  Secure under https, Path=/. Idle timeout 60 min, absolute 24 h; logout revokes the row, so a
  replayed cookie fails.
- CSRF: a synchronizer token stored with the session, required on every state-changing request
  made with the cookie (form field `csrf_token` or header `X-CSRF-Token`). Bearer requests carry
  no ambient credential and need none. The login form itself uses a double-submit token.
- Throttles (server/admin/throttle.py, a store every worker shares): 5 failed logins from one
  address within 60 s -> 429 for 60 s from the 5th; wrong bearer tokens the same, counted apart.
  Only failures count, and the lockout is tested before the secret. The address is the resolved
  client (server/middleware.py: proxy headers only from APP_TRUSTED_PROXIES).
"""

from __future__ import annotations

import hmac
import logging
import secrets
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Annotated, Any

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError
from fastapi import Depends, HTTPException, Request
from sqlalchemy.orm import Session

from server.admin import store
from server.admin.throttle import Throttle
from server.clock import as_utc, utcnow
from server.db.models import AdminLogin
from server.deps import DbDep, ServicesDep, SettingsDep
from server.tokens import hash_token

log = logging.getLogger("server.admin")

ADMIN_COOKIE = "pl_admin"
LOGIN_COOKIE = "pl_admin_login"
CSRF_FIELD = "csrf_token"
CSRF_HEADER = "x-csrf-token"
IDLE_TIMEOUT = timedelta(minutes=60)
ABSOLUTE_TIMEOUT = timedelta(hours=24)
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})

hasher = PasswordHasher()


def _secret(settings: Any, name: str) -> str | None:
    value = getattr(settings, name, None)
    if value is None:
        return None
    raw = value.get_secret_value() if hasattr(value, "get_secret_value") else str(value)
    return raw or None


# ---- the credential -------------------------------------------------------------------------


def ensure_credential(db: Session, settings: Any) -> str | None:
    """Make the stored hash match APP_ADMIN_PASSWORD, or generate a password if none exists.

    Returns the generated password (the caller shows it once) or None. Commits.
    """
    configured = _secret(settings, "admin_password")
    row = store.get_credential(db)
    if configured is not None:
        if row is not None:
            try:
                hasher.verify(row.password_hash, configured)
                return None
            except (VerificationError, InvalidHashError):
                pass
        store.set_credential(db, hasher.hash(configured))
        db.commit()
        return None
    if row is not None:
        return None
    generated = secrets.token_urlsafe(15)
    store.set_credential(db, hasher.hash(generated))
    db.commit()
    return generated


def bootstrap_admin(
    session_factory: Callable[[], Session], settings: Any, base_url: str = ""
) -> None:
    """At startup: store the password's hash; log the login (and a generated password, once)."""
    with session_factory() as db:
        generated = ensure_credential(db, settings)
    url = f"{base_url.rstrip('/')}/admin/login" if base_url else "/admin/login"
    if generated is not None:
        # Printed exactly once: the next start finds the hash and cannot recover the password.
        log.warning(
            "Admin login: %s. Generated admin password (shown only now; set"
            " APP_ADMIN_PASSWORD to choose one): %s",
            url,
            generated,
        )
    elif _secret(settings, "admin_password") is not None:
        log.warning("Admin login: %s (password from APP_ADMIN_PASSWORD)", url)
    else:
        log.warning(
            "Admin login: %s (password generated at the first start and printed then; set"
            " APP_ADMIN_PASSWORD to replace it)",
            url,
        )


def verify_password(db: Session, settings: Any, password: str) -> bool:
    ensure_credential(db, settings)
    row = store.get_credential(db)
    if row is None:
        return False
    try:
        hasher.verify(row.password_hash, password)
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False
    if hasher.check_needs_rehash(row.password_hash):
        store.set_credential(db, hasher.hash(password))
        db.commit()
    return True


def client_address(request: Request) -> str:
    return request.client.host if request.client else "unknown"


# ---- sessions -------------------------------------------------------------------------------


def is_https(request: Request) -> bool:
    return request.url.scheme == "https"


def start_session(db: Session, request: Request) -> tuple[str, AdminLogin]:
    """A new session with a new token; the one the browser presented (if any) is revoked."""
    now = utcnow()
    old = request.cookies.get(ADMIN_COOKIE)
    if old:
        prev = store.find_admin_session(db, hash_token(old))
        if prev is not None and prev.revoked_at is None:
            prev.revoked_at = now
    token = secrets.token_urlsafe(32)
    row = store.create_admin_session(
        db, hash_token(token), secrets.token_urlsafe(32), client_address(request)
    )
    return token, row


def set_session_cookie(response: Any, request: Request, token: str) -> None:
    response.set_cookie(
        ADMIN_COOKIE,
        token,
        max_age=int(ABSOLUTE_TIMEOUT.total_seconds()),
        httponly=True,
        samesite="strict",
        secure=is_https(request),
        path="/",
    )


def clear_session_cookie(response: Any, request: Request) -> None:
    response.delete_cookie(
        ADMIN_COOKIE, path="/", httponly=True, samesite="strict", secure=is_https(request)
    )


def session_valid(row: AdminLogin | None, now: datetime) -> bool:
    if row is None or row.revoked_at is not None:
        return False
    created = as_utc(row.created_at)
    seen = as_utc(row.last_seen_at)
    assert created is not None and seen is not None
    return now - created <= ABSOLUTE_TIMEOUT and now - seen <= IDLE_TIMEOUT


@dataclass(frozen=True)
class AdminPrincipal:
    kind: str  # "session" | "token"
    session_pk: int | None
    csrf_token: str | None

    @property
    def actor(self) -> str:
        return f"admin-session:{self.session_pk}" if self.kind == "session" else "admin-token"


def _refuse(
    request: Request, status: int = 401, detail: str = "admin login required"
) -> HTTPException:
    if request.url.path.startswith("/admin") and request.method in SAFE_METHODS:
        return HTTPException(status_code=303, detail=detail, headers={"Location": "/admin/login"})
    headers = {"WWW-Authenticate": "Bearer"} if status == 401 else None
    return HTTPException(status_code=status, detail=detail, headers=headers)


def check_token(request: Request, settings: Any, throttle: Throttle | None) -> bool:
    """Whether the Authorization header holds the bearer token. A wrong one counts as a failure of
    the request's address; a locked-out address gets 429 before its token is looked at."""
    scheme, _, value = request.headers.get("authorization", "").partition(" ")
    expected = _secret(settings, "admin_token")
    if scheme.lower() != "bearer" or not expected or not value:
        return False
    address = client_address(request)
    if throttle is not None and not throttle.allowed(address):
        retry = throttle.retry_after(address)
        raise HTTPException(
            429, f"too many wrong tokens; retry in {retry} s", headers={"Retry-After": str(retry)}
        )
    if hmac.compare_digest(value.strip().encode(), expected.encode()):
        return True
    if throttle is not None:
        throttle.failed(address)
    return False


def authenticate(
    request: Request, db: Session, settings: Any, token_throttle: Throttle | None = None
) -> AdminPrincipal | None:
    """The admin principal of a request, or None (no valid bearer token or session cookie)."""
    if request.headers.get("authorization", ""):
        if check_token(request, settings, token_throttle):
            return AdminPrincipal("token", None, None)
        return None  # a wrong Authorization header never falls back to a cookie
    token = request.cookies.get(ADMIN_COOKIE)
    if not token:
        return None
    row = store.find_admin_session(db, hash_token(token))
    now = utcnow()
    if not session_valid(row, now):
        return None
    assert row is not None
    row.last_seen_at = now
    db.commit()
    return AdminPrincipal("session", row.id, row.csrf_token)


async def check_csrf(request: Request, principal: AdminPrincipal) -> None:
    """Cookie-authenticated state changes must carry the session's CSRF token."""
    if principal.kind != "session" or request.method in SAFE_METHODS:
        return
    sent = request.headers.get(CSRF_HEADER)
    if not sent:
        ctype = request.headers.get("content-type", "")
        if ctype.startswith(("application/x-www-form-urlencoded", "multipart/form-data")):
            form = await request.form()  # cached by Starlette: the handler reads it again
            value = form.get(CSRF_FIELD)
            sent = value if isinstance(value, str) else None
    if (
        not sent
        or not principal.csrf_token
        or not hmac.compare_digest(sent.encode(), principal.csrf_token.encode())
    ):
        raise HTTPException(status_code=403, detail="CSRF token missing or invalid")


def end_session(db: Session, principal: AdminPrincipal) -> None:
    """Logout: revoke the login row (its cookie no longer works anywhere), audited."""
    if principal.session_pk is not None:
        row = db.get(AdminLogin, principal.session_pk)
        if row is not None:
            row.revoked_at = utcnow()
    store.add_audit(db, principal.actor, "logout")
    db.commit()


async def require_admin(
    request: Request, db: DbDep, settings: SettingsDep, services: ServicesDep
) -> AdminPrincipal:
    """Every /admin and /api/admin route depends on this: bearer token (throttled per address)
    or valid session + CSRF."""
    principal = authenticate(request, db, settings, services.token_throttle)
    if principal is None:
        raise _refuse(request)
    await check_csrf(request, principal)
    return principal


AdminDep = Annotated[AdminPrincipal, Depends(require_admin)]

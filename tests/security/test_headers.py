"""Security headers on every response of the real app; the docs are off unless debug."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI

from server import middleware
from tests.security.conftest import BEARER, TestClient, browser, make_settings, participant

REQUIRED = {
    "x-content-type-options": "nosniff",
    "referrer-policy": "no-referrer",
    "x-frame-options": "DENY",
}
REQUIRED_CSP = [
    "default-src 'self'",
    "script-src 'self'",
    "style-src 'self'",
    "frame-ancestors 'none'",
    "object-src 'none'",
    "base-uri 'none'",
]


def flat_routes(app: FastAPI) -> list[Any]:
    """Every registered route with its full path (FastAPI >= 0.16x nests included routers)."""
    try:
        from fastapi.routing import iter_route_contexts
    except ImportError:
        return list(app.routes)
    return list(iter_route_contexts(app.routes))


def route_requests(app: FastAPI) -> list[tuple[str, str]]:
    out = []
    for route in flat_routes(app):
        path = getattr(route, "path", "")
        if not path:
            continue
        path = re.sub(r"\{[^}]+\}", "x", path)
        for method in sorted((getattr(route, "methods", None) or {"GET"}) - {"HEAD", "OPTIONS"}):
            out.append((method, path))
    return out


def check(response: Any) -> None:
    where = f"{response.request.method} {response.request.url.path} -> {response.status_code}"
    for name, value in REQUIRED.items():
        assert response.headers.get(name) == value, f"{name} missing on {where}"
    csp = response.headers.get("content-security-policy", "")
    for directive in REQUIRED_CSP:
        assert directive in csp, f"CSP lacks {directive!r} on {where}"
    assert "unsafe-inline" not in csp and "unsafe-eval" not in csp, where


def test_headers_on_every_route_anonymous_participant_and_admin(app: FastAPI) -> None:
    requests = route_requests(app)
    assert ("POST", "/api/predictions") in requests and ("GET", "/api/session") in requests
    clients = {
        "anonymous": browser(app),
        "participant": participant(app),
        "admin": TestClient(app, headers=BEARER),
    }
    seen = 0
    for client in clients.values():
        for method, path in requests:
            kwargs: dict[str, Any] = {"follow_redirects": False}
            if method in {"POST", "PUT", "PATCH", "DELETE"}:
                kwargs["json"] = {}
            check(client.request(method, path, **kwargs))
            seen += 1
    assert seen >= 3 * 20


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("GET", "/no/such/page"),
        ("GET", "/api/no-such-endpoint"),
        ("GET", "/admin/no-such-page"),
        ("GET", "/static/no-such-file.js"),
        ("GET", "/static/js/main.js"),
        ("GET", "/?participant=" + "x" * 300),
        ("DELETE", "/api/predictions"),
        ("POST", "/api/predictions"),
        ("GET", "/healthz"),
    ],
)
def test_headers_on_errors_statics_and_odd_requests(app: FastAPI, method: str, path: str) -> None:
    check(participant(app).request(method, path, content=b"{not json", follow_redirects=False))


def test_413_carries_the_headers_too(app: FastAPI) -> None:
    response = participant(app).post("/api/events", content=b"x" * (70 * 1024))
    assert response.status_code == 413
    check(response)


@pytest.mark.parametrize("debug", [False, True])
def test_docs_only_in_debug(tmp_path: Path, debug: bool) -> None:
    from server.app import create_app

    application = create_app(make_settings(tmp_path, debug=debug))
    with TestClient(application) as client:
        for path in middleware.DOCS_PATHS:
            response = client.get(path)
            assert response.status_code == (200 if debug else 404), path
        if debug:
            # The relaxed CSP is for the interactive docs only.
            check(client.get("/healthz"))

"""Security headers on every response, a 64 KiB request body limit, the docs switch, the client's
address (proxy headers only from APP_TRUSTED_PROXIES), HEAD answered as GET.

Every middleware is plain ASGI (no BaseHTTPMiddleware): none buffers a body, and the limit holds
for chunked uploads that carry no Content-Length.
"""

from __future__ import annotations

import ipaddress
import json
from typing import Any

from fastapi import FastAPI
from starlette.datastructures import MutableHeaders
from starlette.types import ASGIApp, Message, Receive, Scope, Send
from uvicorn.middleware.proxy_headers import ProxyHeadersMiddleware

MAX_BODY_BYTES = 64 * 1024
# Larger bodies by path prefix: a study's config text (a big maze is tens of kB of layout).
LARGER_BODIES: tuple[tuple[str, int], ...] = (("/api/admin/studies", 4 * 1024 * 1024),)

CONTENT_SECURITY_POLICY = "; ".join(
    [
        "default-src 'self'",
        "script-src 'self'",
        "style-src 'self'",
        "img-src 'self' data:",
        "connect-src 'self'",
        "form-action 'self'",
        "frame-ancestors 'none'",
        "object-src 'none'",
        "base-uri 'none'",
    ]
)

SECURITY_HEADERS: dict[str, str] = {
    "content-security-policy": CONTENT_SECURITY_POLICY,
    "x-content-type-options": "nosniff",
    "referrer-policy": "no-referrer",
    "x-frame-options": "DENY",
    "cross-origin-opener-policy": "same-origin",
}

DOCS_PATHS = ("/docs", "/redoc", "/openapi.json")


def docs_kwargs(debug: bool) -> dict[str, Any]:
    """FastAPI() arguments: the interactive docs and the schema exist only in debug."""
    if debug:
        return {"docs_url": "/docs", "redoc_url": "/redoc", "openapi_url": "/openapi.json"}
    return {"docs_url": None, "redoc_url": None, "openapi_url": None}


class SecurityHeadersMiddleware:
    """Adds SECURITY_HEADERS to every HTTP response that does not set its own value."""

    def __init__(self, app: ASGIApp, *, debug: bool = False) -> None:
        self.app = app
        self.debug = debug

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        # Swagger UI and ReDoc load CDN and inline scripts: in debug only, they go without CSP.
        relaxed = self.debug and str(scope.get("path", "")).startswith(DOCS_PATHS[:2])

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                for name, value in SECURITY_HEADERS.items():
                    if relaxed and name == "content-security-policy":
                        continue
                    if name not in headers:
                        headers.append(name, value)
            await send(message)

        await self.app(scope, receive, send_with_headers)


class _BodyTooLarge(Exception):
    pass


async def _send_status(send: Send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
                (b"connection", b"close"),
            ],
        }
    )
    await send({"type": "http.response.body", "body": body})


class BodyLimitMiddleware:
    """413 for a request body over `max_bytes`, by Content-Length or by counting the chunks read.

    When the count trips mid-stream, the app's own reaction (often a 400 "error parsing the body")
    is swallowed and a 413 is sent instead, so the handler never sees a truncated body.
    """

    def __init__(
        self,
        app: ASGIApp,
        *,
        max_bytes: int = MAX_BODY_BYTES,
        larger: tuple[tuple[str, int], ...] = LARGER_BODIES,
    ) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.larger = larger

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path = scope.get("path", "")
        max_bytes = next((n for p, n in self.larger if path.startswith(p)), self.max_bytes)
        too_large_detail = f"request body larger than {max_bytes} bytes"
        for name, value in scope.get("headers", []):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    await _send_status(send, 400, "invalid Content-Length")
                    return
                if declared > max_bytes:
                    await _send_status(send, 413, too_large_detail)
                    return

        received = 0
        too_large = False
        response_started = False

        async def counting_receive() -> Message:
            nonlocal received, too_large
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > max_bytes:
                    too_large = True
                    raise _BodyTooLarge
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal response_started
            if too_large:
                return
            if message["type"] == "http.response.start":
                response_started = True
            await send(message)

        try:
            await self.app(scope, counting_receive, guarded_send)
        except _BodyTooLarge:
            pass
        except Exception:
            if not too_large:
                raise
        if too_large and not response_started:
            await _send_status(send, 413, too_large_detail)


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


class ClientAddressMiddleware:
    """scope["client"] is the socket's peer, unless that peer is one of `trusted_proxies`: then
    uvicorn's ProxyHeadersMiddleware takes the client from X-Forwarded-For (the nearest address
    not itself trusted) and the scheme from X-Forwarded-Proto. A forwarded value that is not an
    IP address is ignored. Everything downstream (throttles, audit, logs) reads
    request.client.host and so sees the resolved address; `python -m server` runs uvicorn with
    its own proxy handling off, so this is the only place a forwarded header is believed."""

    _PEER = "pl.peer"

    def __init__(self, app: ASGIApp, *, trusted_proxies: list[str]) -> None:
        self.app = app
        self.resolve = (
            ProxyHeadersMiddleware(self._checked, trusted_hosts=trusted_proxies)  # type: ignore[arg-type]
            if trusted_proxies
            else None
        )

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if self.resolve is None or scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        scope[self._PEER] = scope.get("client")
        await self.resolve(scope, receive, send)  # type: ignore[arg-type]

    async def _checked(self, scope: Scope, receive: Receive, send: Send) -> None:
        client = scope.get("client")
        if client and not _is_ip(client[0]):
            scope["client"] = scope[self._PEER]
        await self.app(scope, receive, send)


class HeadAsGetMiddleware:
    """HEAD is answered as GET without the body (RFC 9110 9.3.2): FastAPI routes declare GET
    only, and a HEAD to them would be 405. The headers, Content-Length included, are GET's."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "HEAD":
            await self.app(scope, receive, send)
            return

        async def send_headers_only(message: Message) -> None:
            if message["type"] == "http.response.body":
                if message.get("more_body", False):
                    return
                message = {"type": "http.response.body", "body": b"", "more_body": False}
            await send(message)

        await self.app({**scope, "method": "GET"}, receive, send_headers_only)


def install(
    app: FastAPI,
    *,
    debug: bool = False,
    max_body_bytes: int = MAX_BODY_BYTES,
    trusted_proxies: list[str] | None = None,
) -> None:
    """Adds the middlewares: the client's address outermost (everything inside sees it), then
    the headers (so a 413 carries them too), HEAD as GET, the body limit."""
    app.add_middleware(BodyLimitMiddleware, max_bytes=max_body_bytes)
    app.add_middleware(HeadAsGetMiddleware)
    app.add_middleware(SecurityHeadersMiddleware, debug=debug)
    app.add_middleware(ClientAddressMiddleware, trusted_proxies=trusted_proxies or [])

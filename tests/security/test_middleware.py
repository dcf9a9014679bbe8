"""The middlewares on a bare app: headers always, 413 by Content-Length and by counting chunks."""

from collections.abc import AsyncIterator
from typing import Any

import httpx
import pytest
from fastapi import FastAPI, HTTPException, Request
from pydantic import BaseModel

from server import middleware
from tests.faults.harness import run_async

REQUIRED_CSP = [
    "default-src 'self'",
    "script-src 'self'",
    "style-src 'self'",
    "frame-ancestors 'none'",
    "object-src 'none'",
    "base-uri 'none'",
]


class Body(BaseModel):
    text: str


def make_app(debug: bool = False) -> tuple[FastAPI, list[str]]:
    stored: list[str] = []
    app = FastAPI(**middleware.docs_kwargs(debug))

    @app.post("/store")
    def store(body: Body) -> dict[str, int]:
        stored.append(body.text)
        return {"n": len(stored)}

    @app.post("/raw")
    async def raw(request: Request) -> dict[str, int]:
        data = await request.body()
        stored.append(data.decode())
        return {"n": len(data)}

    @app.get("/ok")
    def ok() -> dict[str, str]:
        return {"status": "ok"}

    @app.get("/boom")
    def boom() -> None:
        raise HTTPException(418, "teapot")

    middleware.install(app, debug=debug)
    return app, stored


def call(app: FastAPI, method: str, path: str, **kwargs: Any) -> httpx.Response:
    async def go() -> httpx.Response:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://testserver") as client:
            return await client.request(method, path, **kwargs)

    return run_async(go)


def assert_security_headers(headers: object) -> None:
    csp = headers["content-security-policy"]  # type: ignore[index]
    for directive in REQUIRED_CSP:
        assert directive in csp
    assert headers["x-content-type-options"] == "nosniff"  # type: ignore[index]
    assert headers["referrer-policy"] == "no-referrer"  # type: ignore[index]
    assert headers["x-frame-options"] == "DENY"  # type: ignore[index]


@pytest.mark.parametrize(
    ("method", "path", "status"),
    [("GET", "/ok", 200), ("GET", "/nowhere", 404), ("GET", "/boom", 418),
     ("POST", "/store", 422), ("GET", "/store", 405)],
)  # fmt: skip
def test_headers_on_every_response(method: str, path: str, status: int) -> None:
    app, _ = make_app()
    response = call(app, method, path)
    assert response.status_code == status
    assert_security_headers(response.headers)


def test_docs_off_unless_debug() -> None:
    for path in middleware.DOCS_PATHS:
        assert call(make_app(debug=False)[0], "GET", path).status_code == 404
        assert call(make_app(debug=True)[0], "GET", path).status_code == 200


def test_body_at_the_limit_is_accepted() -> None:
    app, stored = make_app()
    body = b"x" * middleware.MAX_BODY_BYTES
    response = call(app, "POST", "/raw", content=body)
    assert response.status_code == 200
    assert len(stored) == 1


def test_body_over_the_limit_by_content_length_gets_413() -> None:
    app, stored = make_app()
    text = "x" * middleware.MAX_BODY_BYTES
    response = call(app, "POST", "/store", json={"text": text})
    assert response.status_code == 413
    assert_security_headers(response.headers)
    assert stored == []


async def chunks(total: int, size: int = 8192) -> AsyncIterator[bytes]:
    yield b'{"text": "'
    sent = 0
    while sent < total:
        yield b"y" * min(size, total - sent)
        sent += size
    yield b'"}'


@pytest.mark.parametrize("path", ["/store", "/raw"])
def test_chunked_body_over_the_limit_gets_413(path: str) -> None:
    app, stored = make_app()
    json_type = {"content-type": "application/json"}
    response = call(app, "POST", path, content=chunks(100_000), headers=json_type)
    assert response.status_code == 413
    assert stored == []


def test_chunked_body_under_the_limit_passes() -> None:
    app, stored = make_app()
    json_type = {"content-type": "application/json"}
    response = call(app, "POST", "/store", content=chunks(1000), headers=json_type)
    assert response.status_code == 200
    assert stored == ["y" * 1000]


def test_invalid_content_length_is_refused() -> None:
    app, stored = make_app()
    headers = {"content-length": "nope"}
    response = call(app, "POST", "/raw", content=b"abc", headers=headers)
    assert response.status_code == 400
    assert stored == []

"""JSON request bodies, parsed strictly: an object with a key given twice is refused (422), where
every JSON parser here would silently keep the last value; and a body is JSON only under a JSON
Content-Type (`application/json` or `application/*+json`), as FastAPI decides for its own body
parameters.

Routers whose bodies FastAPI parses use StrictJsonRoute; the prediction route, which parses with
pydantic's own parser, calls `require_json_content_type` and `refuse_repeated_keys`
(server/participant/schemas.py).
"""

from __future__ import annotations

import email.message
import json
from collections.abc import Callable, Coroutine
from typing import Any

from fastapi import Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.routing import APIRoute


class DuplicateKey(ValueError):
    pass


def _unique_object(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    obj = dict(pairs)
    if len(obj) != len(pairs):
        seen: set[str] = set()
        for key, _value in pairs:
            if key in seen:
                raise DuplicateKey(f"the key {key!r} is given twice")
            seen.add(key)
    return obj


def loads_unique(raw: bytes | str) -> Any:
    """json.loads, refusing an object with a repeated key (json.JSONDecodeError, as FastAPI
    expects of a body parser)."""
    try:
        return json.loads(raw, object_pairs_hook=_unique_object)
    except DuplicateKey as e:
        doc = raw.decode("utf-8", "replace") if isinstance(raw, bytes) else raw
        raise json.JSONDecodeError(str(e), doc, 0) from None


def is_json_content_type(value: str | None) -> bool:
    if not value:
        return False
    if value == "application/json":  # what every client of this API sends: no parsing
        return True
    message = email.message.Message()
    message["content-type"] = value
    subtype = message.get_content_subtype()
    return message.get_content_maintype() == "application" and (
        subtype == "json" or subtype.endswith("+json")
    )


def body_error(kind: str, msg: str, error: str | None = None) -> RequestValidationError:
    """A refusal of the whole body, shaped as FastAPI's own (loc ["body"])."""
    detail: dict[str, Any] = {"type": kind, "loc": ("body",), "msg": msg, "input": None}
    if error is not None:
        detail["ctx"] = {"error": error}
    return RequestValidationError([detail])


def require_json_content_type(content_type: str | None) -> None:
    """For a body read outside FastAPI: a non-JSON Content-Type refused as FastAPI does."""
    if not is_json_content_type(content_type):
        raise body_error(
            "model_attributes_type",
            "Input should be a valid dictionary or object to extract fields from",
        )


def refuse_repeated_keys(raw: bytes, keys_seen: int) -> None:
    """For a body another parser has read: refuse a repeated key. `keys_seen`: the distinct keys
    that parser found (a flat object's fields); the full check runs only when the raw text may
    hold more keys than that."""
    # Every key is followed by one colon; colons inside strings only add to the count. So a
    # body with no more colons than the keys its parser found cannot have repeated one.
    if raw.count(b":") > keys_seen:
        try:
            loads_unique(raw)
        except json.JSONDecodeError as e:
            raise body_error("json_invalid", "JSON decode error", e.msg) from None


class StrictJsonRequest(Request):
    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            self._json = loads_unique(await self.body())
        return self._json


class StrictJsonRoute(APIRoute):
    """An APIRoute whose JSON body refuses repeated keys (FastAPI answers 422 json_invalid)."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def strict(request: Request) -> Response:
            return await handler(StrictJsonRequest(request.scope, request.receive))

        return strict

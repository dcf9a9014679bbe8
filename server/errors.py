"""Errors a request can end in, shared by every part of the server; app.py turns them into
responses (status code, `detail`, and for a FieldError the field it names)."""

from __future__ import annotations

from typing import Any

NO_SESSION = "no valid study session: open the study link again"


class StoreError(Exception):
    """A refusal with a status code and a message for the client."""

    status_code = 400

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class FieldError(StoreError):
    """422: a well-formed body that does not fit this session (wrong block, step out of range)."""

    status_code = 422

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f"{field_name}: {message}")
        self.field = field_name


class Conflict(StoreError):
    """409: another payload is stored under this key (the refused one is kept)."""

    status_code = 409


class NotFound(StoreError):
    """404: no such thing (a study slug, ...)."""

    status_code = 404


class Unauthorized(StoreError):
    status_code = 401

    @classmethod
    def no_session(cls) -> Unauthorized:
        """The one answer to a missing, unknown or other study's session cookie."""
        return cls(NO_SESSION)


class Forbidden(StoreError):
    status_code = 403


class Incomplete(StoreError):
    """409 from /api/complete: what is still missing."""

    status_code = 409

    def __init__(self, missing: dict[str, Any]) -> None:
        super().__init__("the study is not finished: some responses are missing")
        self.missing = missing


class TooManyRequests(StoreError):
    """429: over a rate limit; `retry_after` whole seconds (the Retry-After header)."""

    status_code = 429

    def __init__(self, retry_after: int) -> None:
        super().__init__(f"too many requests; try again in {retry_after} s")
        self.retry_after = retry_after

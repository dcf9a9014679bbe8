"""The admin forms' way back: a POST answers 303 to the page it came from with the outcome in the
query (the error shown beside its form, or a message), so no form ever leaves the page for a raw
JSON error."""

from __future__ import annotations

from typing import Literal
from urllib.parse import quote, urlencode

from fastapi import Request
from fastapi.responses import RedirectResponse

ReturnTo = Literal["dashboard", "session"]
FORMS = frozenset({"exclusions", "withdraw", "delete", "find"})


def back(
    return_to: str, session_id: str, form: str, *, error: str = "", message: str = ""
) -> RedirectResponse:
    """303 to the page the form came from, carrying the outcome: the error shows beside `form`
    (never a raw JSON page), a message on top. Only two targets: no open redirect."""
    params = {"form": form, "error": error} if error else {"message": message}
    if return_to == "session" and session_id:
        url = f"/admin/sessions/{quote(session_id, safe='')}"
    else:
        url = "/admin"
    return RedirectResponse(f"{url}?{urlencode(params)}#{form}", status_code=303)


def form_outcome(request: Request) -> dict[str, str | None]:
    """The form/error/message query parameters a redirect from back() carries."""
    form = request.query_params.get("form") or "exclusions"
    return {
        "form": form if form in FORMS else "exclusions",
        "error": request.query_params.get("error"),
        "message": request.query_params.get("message"),
    }

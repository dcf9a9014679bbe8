"""The participant API of docs/api.md: session state, every write; identity = cookie.

Every write goes through the group-commit writer (server/db/writer.py): the handler only waits, in
the event loop, for the batch holding its operation to be committed, and the acknowledgement is
sent after that COMMIT. One writer per process means SQLite's write lock is never fought over.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, TypeVar

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse, Response
from sqlalchemy.orm import Session

from server.db.models import ParticipantSession
from server.db.writer import session_op
from server.deps import ReadDbDep, ServicesDep
from server.errors import StoreError, TooManyRequests, Unauthorized
from server.jsonbody import StrictJsonRoute
from server.participant import availability, state, writes
from server.participant.entry import consent_entry
from server.participant.idempotency import Ack
from server.participant.predictions import PredictionOp
from server.participant.schemas import (
    CompleteIn,
    ConsentIn,
    EventIn,
    FinalIn,
    PredictionIn,
    QuestionnaireIn,
    parse_json_body,
    questionnaire_model,
)
from server.participant.scope import SESSION_COOKIE, Scope, ScopeDep
from server.participant.sessions import participant_session

router = APIRouter(prefix="/api", tags=["participant"], route_class=StrictJsonRoute)

COOKIE_NAME = SESSION_COOKIE  # the default study's; a slug's is Scope.session_cookie
# The session cookie survives a browser restart; resume by participant id covers the rest.
SESSION_COOKIE_MAX_AGE_S = 14 * 24 * 3600
T = TypeVar("T")
NO_STORE = {"Cache-Control": "no-store"}


def client_address(request: Request) -> str:
    """The client's address (the hardening middleware resolves trusted proxies before this)."""
    return request.client.host if request.client else "unknown"


def get_participant(request: Request, db: ReadDbDep, scope: ScopeDep) -> ParticipantSession:
    """The session of the study's cookie, for reads (writes look it up in their operation)."""
    return participant_session(db, scope.runtime, request.cookies.get(scope.session_cookie))


ParticipantDep = Annotated[ParticipantSession, Depends(get_participant)]


async def submit_orm(services: ServicesDep, fn: Callable[[Session], T]) -> T:
    """fn(Session) run by the writer; a StoreError it raised is raised after the commit, so what
    it wrote first (a 409's submission_conflicts row) is kept."""
    result: T = await services.writer.submit(session_op(fn, keep_on=(StoreError,)))
    return result


async def write(
    request: Request,
    services: ServicesDep,
    scope: Scope,
    fn: Callable[[Session, ParticipantSession], T],
) -> T:
    """fn(db, the cookie's session) run by the writer (submit_orm)."""
    token = request.cookies.get(scope.session_cookie)
    runtime = scope.runtime
    return await submit_orm(services, lambda db: fn(db, participant_session(db, runtime, token)))


def set_session_cookie(response: Response, request: Request, scope: Scope, token: str) -> None:
    response.set_cookie(
        scope.session_cookie, token, max_age=SESSION_COOKIE_MAX_AGE_S, path=scope.cookie_path,
        httponly=True, samesite="lax", secure=request.url.scheme == "https",
    )  # fmt: skip


def _ack(ack: Ack) -> JSONResponse:
    return JSONResponse(ack.as_dict(), headers=NO_STORE)


@router.get("/session")
def get_session_state(
    request: Request, db: ReadDbDep, services: ServicesDep, scope: ScopeDep
) -> JSONResponse:
    """The resume state: protocol texts, every trial with the steps already stored (and only the
    moves already revealed), progress; before consent, the protocol alone."""
    runtime = scope.runtime
    token = request.cookies.get(scope.session_cookie)
    if not token:
        ticket = services.links.read_entry(
            request.cookies.get(scope.entry_cookie), study=scope.slug
        )
        if ticket is None:
            raise Unauthorized.no_session()
        return JSONResponse(state.entry_state(runtime, ticket), headers=NO_STORE)
    sess = participant_session(db, runtime, token)
    body = state.session_state(db, runtime, sess, services.hot_cache)
    return JSONResponse(body, headers=NO_STORE)


@router.post("/consent")
async def post_consent(
    body: ConsentIn, request: Request, services: ServicesDep, scope: ScopeDep
) -> JSONResponse:
    """Record consent (idempotent: the first time is kept). With an entry token, this creates the
    session (one, however often it is sent) and sets its cookie."""
    ticket = None
    if not request.cookies.get(scope.session_cookie):
        ticket = services.links.read_entry(
            request.cookies.get(scope.entry_cookie), study=scope.slug
        )
    if ticket is None:
        return JSONResponse(await write(request, services, scope, writes.record_consent))
    address = client_address(request)
    if not services.entry_limiter.allow("consent", address):
        raise TooManyRequests(services.entry_limiter.retry_after("consent", address))
    runtime, links = scope.runtime, services.links
    token = links.session_token(ticket)
    user_agent = request.headers.get("user-agent")
    # Paused or closed: 409 for a new session (a pilot's passes, an existing one resumes).
    refuse_new = None if ticket.pilot else await availability.refusal(services, runtime.config_id)
    done = await submit_orm(
        services, lambda db: consent_entry(db, runtime, ticket, token, user_agent, refuse_new)
    )
    response = JSONResponse(done, headers=NO_STORE)
    set_session_cookie(response, request, scope, token)
    response.delete_cookie(scope.entry_cookie, path=scope.cookie_path)
    return response


# The body is parsed by pydantic's own JSON parser (one pass in Rust) instead of a FastAPI body
# parameter (json.loads, then validation): on the hottest route that was a measurable share of
# its cost (docs/benchmarks.md, Load). The OpenAPI schema still documents it.
PREDICTION_BODY = {
    "required": True,
    "content": {"application/json": {"schema": PredictionIn.model_json_schema()}},
}


@router.post("/predictions", openapi_extra={"requestBody": PREDICTION_BODY})
async def post_prediction(request: Request, services: ServicesDep, scope: ScopeDep) -> JSONResponse:
    """One arrow-key prediction; a retry gets the original acknowledgement."""
    body = parse_json_body(PredictionIn, await request.body(), request.headers.get("content-type"))
    token = request.cookies.get(scope.session_cookie)
    if not token:
        raise Unauthorized.no_session()
    op = PredictionOp(scope.runtime, services.hot_cache, token, body)
    return _ack(await services.writer.submit(op))


@router.post("/events")
async def post_event(
    body: EventIn, request: Request, services: ServicesDep, scope: ScopeDep
) -> JSONResponse:
    """A page event (blur, visibility, fullscreen, reload, early press, offline)."""
    return _ack(
        await write(request, services, scope, lambda db, s: writes.record_event(db, s, body))
    )


# The questionnaire's fields are the study's items ([study.questionnaire] items): its body model
# is built from them (schemas.questionnaire_model); the OpenAPI schema shows the paper's.
QUESTIONNAIRE_BODY = {
    "required": True,
    "content": {"application/json": {"schema": QuestionnaireIn.model_json_schema()}},
}


@router.post("/questionnaire", openapi_extra={"requestBody": QUESTIONNAIRE_BODY})
async def post_questionnaire(
    request: Request, services: ServicesDep, scope: ScopeDep
) -> JSONResponse:
    """The Likert questionnaire after a block: one field per item of the study."""
    items = scope.runtime.item_names
    raw = await request.body()
    body = parse_json_body(questionnaire_model(items), raw, request.headers.get("content-type"))
    return _ack(
        await write(
            request, services, scope, lambda db, s: writes.record_questionnaire(db, s, body, items)
        )
    )


@router.post("/final")
async def post_final(
    body: FinalIn, request: Request, services: ServicesDep, scope: ScopeDep
) -> JSONResponse:
    """Age, gender and the two rankings of the robots."""
    runtime = scope.runtime
    return _ack(
        await write(
            request, services, scope, lambda db, s: writes.record_final(db, runtime, s, body)
        )
    )


@router.post("/complete")
async def post_complete(
    body: CompleteIn, request: Request, services: ServicesDep, scope: ScopeDep
) -> JSONResponse:
    """Finish: 409 listing what is missing, else the completion code and redirect URL."""
    runtime = scope.runtime
    done = await write(request, services, scope, lambda db, s: writes.complete(db, runtime, s))
    services.study_statuses.forget(runtime.config_id)  # the cap may have closed the study
    return JSONResponse(done, headers=NO_STORE)

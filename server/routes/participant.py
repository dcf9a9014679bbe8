"""The participant API of docs/api.md: session state, every write; identity = cookie.

Every write goes through the group-commit writer (server/writer.py): the handler only waits, in
the event loop, for the batch holding its operation to be committed, and the acknowledgement is
sent after that COMMIT. One writer per process means SQLite's write lock is never fought over.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from sqlalchemy.orm import Session

from server import predictions, store
from server.deps import (
    COOKIE_NAME,
    ParticipantDep,
    ReadSessionDep,
    RuntimeDep,
    submit,
    submit_orm,
)
from server.models import StudySession
from server.schemas import (
    CompleteIn,
    ConsentIn,
    EventIn,
    FinalIn,
    PredictionIn,
    QuestionnaireIn,
    parse_json_body,
)

router = APIRouter(prefix="/api", tags=["participant"])

T = TypeVar("T")
NO_STORE = {"Cache-Control": "no-store"}


def _ack(ack: store.Ack) -> JSONResponse:
    return JSONResponse(ack.as_dict(), headers=NO_STORE)


async def write(request: Request, fn: Callable[[Session, StudySession], T]) -> T:
    """fn(db, the cookie's session) run by the writer (deps.submit_orm)."""
    token = request.cookies.get(COOKIE_NAME)
    runtime = request.app.state.runtime
    return await submit_orm(
        request, lambda db: fn(db, store.participant_session(db, runtime, token))
    )


@router.get("/session")
def get_session_state(
    request: Request, db: ReadSessionDep, runtime: RuntimeDep, sess: ParticipantDep
) -> JSONResponse:
    """The resume state: protocol texts, every trial with the steps already stored, progress."""
    state = store.session_state(db, runtime, sess, request.app.state.hot_cache)
    return JSONResponse(state, headers=NO_STORE)


@router.post("/consent")
async def post_consent(body: ConsentIn, request: Request) -> JSONResponse:
    """Record consent (idempotent: the first time is kept)."""
    return JSONResponse(await write(request, store.record_consent))


# The body is parsed by pydantic's own JSON parser (one pass in Rust) instead of a FastAPI body
# parameter (json.loads, then validation): on the hottest route that was a measurable share of
# its cost (docs/benchmarks.md, Load). The OpenAPI schema still documents it.
PREDICTION_BODY = {
    "required": True,
    "content": {"application/json": {"schema": PredictionIn.model_json_schema()}},
}


@router.post("/predictions", openapi_extra={"requestBody": PREDICTION_BODY})
async def post_prediction(request: Request) -> JSONResponse:
    """One arrow-key prediction; a retry gets the original acknowledgement."""
    body = parse_json_body(PredictionIn, await request.body())
    token = request.cookies.get(COOKIE_NAME)
    if not token:
        raise store.Unauthorized("no valid study session: open the study link again")
    state = request.app.state
    return _ack(
        await submit(request, predictions.PredictionOp(state.runtime, state.hot_cache, token, body))
    )


@router.post("/events")
async def post_event(body: EventIn, request: Request) -> JSONResponse:
    """A page event (blur, visibility, fullscreen, reload, early press, offline)."""
    return _ack(await write(request, lambda db, sess: store.record_event(db, sess, body)))


@router.post("/questionnaire")
async def post_questionnaire(body: QuestionnaireIn, request: Request) -> JSONResponse:
    """The 3-item Likert questionnaire after a block."""
    return _ack(await write(request, lambda db, sess: store.record_questionnaire(db, sess, body)))


@router.post("/final")
async def post_final(body: FinalIn, request: Request) -> JSONResponse:
    """Age, gender and the two rankings of the robots."""
    runtime = request.app.state.runtime
    return _ack(await write(request, lambda db, sess: store.record_final(db, runtime, sess, body)))


@router.post("/complete")
async def post_complete(body: CompleteIn, request: Request) -> JSONResponse:
    """Finish: 409 listing what is missing, else the completion code and redirect URL."""
    runtime = request.app.state.runtime
    done = await write(request, lambda db, sess: store.complete(db, runtime, sess))
    return JSONResponse(done, headers=NO_STORE)

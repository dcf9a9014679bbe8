"""The participant API of docs/api.md: session state, every write; identity = cookie."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from server import store
from server.deps import COOKIE_NAME, ParticipantDep, RuntimeDep, SessionDep
from server.schemas import (
    CompleteIn,
    ConsentIn,
    EventIn,
    FinalIn,
    PredictionIn,
    QuestionnaireIn,
    parse_json_body,
)
from server.writer import CommitFailed, Writer

router = APIRouter(prefix="/api", tags=["participant"])


def _ack(ack: store.Ack) -> JSONResponse:
    return JSONResponse(ack.as_dict(), headers={"Cache-Control": "no-store"})


@router.get("/session")
def get_session_state(
    request: Request, db: SessionDep, runtime: RuntimeDep, sess: ParticipantDep
) -> JSONResponse:
    """The resume state: protocol texts, every trial with the steps already stored, progress."""
    state = store.session_state(db, runtime, sess, request.app.state.hot_cache)
    return JSONResponse(state, headers={"Cache-Control": "no-store"})


@router.post("/consent")
def post_consent(body: ConsentIn, db: SessionDep, sess: ParticipantDep) -> JSONResponse:
    """Record consent (idempotent: the first time is kept)."""
    return JSONResponse(store.record_consent(db, sess))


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
    # Async and without SessionDep: the writer thread does the database work (group commit), and
    # this handler only waits, in the event loop, for the batch holding its row to be committed.
    body = parse_json_body(PredictionIn, await request.body())
    token = request.cookies.get(COOKIE_NAME)
    if not token:
        raise store.Unauthorized("no valid study session: open the study link again")
    state = request.app.state
    writer: Writer = state.writer
    try:
        op = store.prediction_op(state.runtime, state.hot_cache, token, body)
        result = await writer.submit(op)
    except CommitFailed:
        return JSONResponse(
            {"detail": "not stored (database error): send it again"},
            status_code=503,
            headers={"Cache-Control": "no-store"},
        )
    if isinstance(result, store.StoreError):
        raise result
    return _ack(result)


@router.post("/events")
def post_event(body: EventIn, db: SessionDep, sess: ParticipantDep) -> JSONResponse:
    """A page event (blur, visibility, fullscreen, reload, early press, offline)."""
    return _ack(store.record_event(db, sess, body))


@router.post("/questionnaire")
def post_questionnaire(body: QuestionnaireIn, db: SessionDep, sess: ParticipantDep) -> JSONResponse:
    """The 3-item Likert questionnaire after a block."""
    return _ack(store.record_questionnaire(db, sess, body))


@router.post("/final")
def post_final(
    body: FinalIn, db: SessionDep, runtime: RuntimeDep, sess: ParticipantDep
) -> JSONResponse:
    """Age, gender and the two rankings of the robots."""
    return _ack(store.record_final(db, runtime, sess, body))


@router.post("/complete")
def post_complete(
    body: CompleteIn, db: SessionDep, runtime: RuntimeDep, sess: ParticipantDep
) -> JSONResponse:
    """Finish: 409 listing what is missing, else the completion code and redirect URL."""
    return JSONResponse(store.complete(db, runtime, sess), headers={"Cache-Control": "no-store"})

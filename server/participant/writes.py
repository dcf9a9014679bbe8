"""Every participant write but the prediction hot path's (server/participant/predictions.py):
consent, page events, questionnaires, the final questionnaire, completion.

Each runs as an ORM operation of the group-commit writer (server/db/writer.py), through
participant.routes. Idempotency (server/participant/idempotency.py): a stored row with the same
client_id and payload is answered with its original acknowledgement; another row under the same
client_id or natural key is a conflict (409, the refused payload kept in submission_conflicts).
"""

from __future__ import annotations

import json
import logging
import secrets
from collections.abc import Callable, Sequence
from datetime import datetime
from typing import Any

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError, SQLAlchemyError
from sqlalchemy.orm import Session

from server.clock import iso, utcnow
from server.db.models import (
    FinalQuestionnaire,
    PageEvent,
    ParticipantSession,
    QuestionnaireResponse,
    SessionStatus,
    SubmissionConflict,
)
from server.errors import Conflict, FieldError, Incomplete
from server.participant.gates import check_open, check_writable
from server.participant.idempotency import Ack, payload_hash, stored_verdict
from server.participant.schemas import Body, EventIn, FinalIn
from server.participant.sessions import touch
from server.participant.state import missing_responses, n_blocks, redirect_url
from server.study import catalog
from server.study.config import PAPER_ITEMS
from server.study.runtime import StudyRuntime

log = logging.getLogger(__name__)


def _conflict(
    db: Session,
    sess: ParticipantSession,
    endpoint: str,
    natural_key: str,
    client_id: str,
    payload: dict[str, Any],
    message: str,
) -> Conflict:
    db.rollback()
    db.add(
        SubmissionConflict(
            session_id=sess.id,
            endpoint=endpoint,
            natural_key=natural_key,
            client_id=client_id,
            payload=json.dumps(payload, sort_keys=True),
        )
    )
    touch(sess)
    db.commit()
    log.warning("409 %s %s (session %s): %s", endpoint, natural_key, sess.public_id, message)
    return Conflict(message)


def _idempotent(
    db: Session,
    sess: ParticipantSession,
    *,
    endpoint: str,
    natural_key: str,
    payload: dict[str, Any],
    by_client_id: Callable[[], Any],
    by_natural_key: Callable[[], Any] | None,
    stored_hash: Callable[[Any], str],
    check_new: Callable[[], None],
    insert: Callable[[datetime], Any],
) -> Ack:
    """The shared write path: duplicate -> original ack, conflict -> 409 (+ row), else insert."""
    h = payload_hash(payload)
    client_id = payload["client_id"]

    def existing() -> Ack | None:
        verdict = stored_verdict(
            by_client_id=by_client_id,
            by_natural_key=by_natural_key,
            client_id=client_id,
            session_id=sess.id,
            submitted_hash=h,
            stored_hash=stored_hash,
            natural_key=natural_key,
        )
        if isinstance(verdict, str):
            raise _conflict(db, sess, endpoint, natural_key, client_id, payload, verdict)
        return verdict

    ack = existing()
    if ack is not None:
        touch(sess)
        db.commit()
        return ack
    check_new()
    now = utcnow()
    insert(now)
    touch(sess)
    try:
        db.commit()
    except IntegrityError:
        # A concurrent retry of the same response won the race: answer as for a duplicate.
        db.rollback()
        ack = existing()
        if ack is None:
            raise
        return ack
    return Ack(client_id, iso(now))


def record_consent(db: Session, sess: ParticipantSession) -> dict[str, str]:
    check_writable(sess)
    if sess.consented_at is None:
        sess.consented_at = utcnow()
    touch(sess)
    db.commit()
    return {"consented_at": iso(sess.consented_at)}


def _event_payload(row: PageEvent) -> dict[str, Any]:
    return {
        "client_id": row.client_id,
        "kind": row.kind,
        "block": row.block,
        "maze_position": row.maze_position,
        "step": row.step,
        "client_ts": row.client_ts,
        "detail": row.detail,
    }


def record_event(db: Session, sess: ParticipantSession, body: EventIn) -> Ack:
    check_writable(sess)
    payload = body.model_dump(mode="json")
    payload["client_id"] = client_id = body.client_id.lower()

    def insert(now: datetime) -> None:
        db.add(
            PageEvent(
                client_id=client_id,
                session_id=sess.id,
                kind=body.kind,
                block=body.block,
                maze_position=body.maze_position,
                step=body.step,
                client_ts=body.client_ts,
                detail=body.detail,
                received_at=now,
            )
        )

    # Events are logged whatever the session's stage (a blur on the consent page is data too).
    return _idempotent(
        db,
        sess,
        endpoint="events",
        natural_key=f"event {client_id}",
        payload=payload,
        by_client_id=lambda: db.scalars(
            select(PageEvent).where(PageEvent.client_id == client_id)
        ).one_or_none(),
        by_natural_key=None,
        stored_hash=lambda row: payload_hash(_event_payload(row)),
        check_new=lambda: None,
        insert=insert,
    )


def record_questionnaire(
    db: Session,
    sess: ParticipantSession,
    body: Body,
    items: Sequence[str] = PAPER_ITEMS,
) -> Ack:
    """One block's answers: every item in `answers` (the config's order); the paper's three
    items also in their own columns, which stay NULL for an item the study does not ask."""
    check_writable(sess)
    payload = body.model_dump(mode="json")
    payload["client_id"] = client_id = payload["client_id"].lower()
    block: int = payload["block"]
    n = n_blocks(sess)
    if not 1 <= block <= n:
        raise FieldError("block", f"block {block} is not a block of this session (1..{n})")
    assignment = sess.assignment
    assert assignment is not None

    answers = {name: int(payload[name]) for name in items}

    def insert(now: datetime) -> None:
        db.add(
            QuestionnaireResponse(
                client_id=client_id,
                session_id=sess.id,
                block=block,
                policy=assignment.policy_order[block - 1],
                robot_color=assignment.robot_colors[block - 1],
                anticipation=answers.get("anticipation"),
                logic=answers.get("logic"),
                surprise=answers.get("surprise"),
                answers=answers,
                payload_hash=payload_hash(payload),
                received_at=now,
            )
        )

    return _idempotent(
        db,
        sess,
        endpoint="questionnaire",
        natural_key=f"questionnaire block={block}",
        payload=payload,
        by_client_id=lambda: db.scalars(
            select(QuestionnaireResponse).where(QuestionnaireResponse.client_id == client_id)
        ).one_or_none(),
        by_natural_key=lambda: db.scalars(
            select(QuestionnaireResponse).where(
                QuestionnaireResponse.session_id == sess.id,
                QuestionnaireResponse.block == block,
            )
        ).one_or_none(),
        stored_hash=lambda row: row.payload_hash,
        check_new=lambda: check_open(sess, "questionnaire"),
        insert=insert,
    )


def record_final(
    db: Session, runtime: StudyRuntime, sess: ParticipantSession, body: FinalIn
) -> Ack:
    check_writable(sess)
    final = runtime.config.study.final
    payload = body.model_dump(mode="json")
    payload["client_id"] = client_id = body.client_id.lower()
    if body.age is not None and not final.age_min <= body.age <= final.age_max:
        raise FieldError("age", f"an integer {final.age_min}..{final.age_max}, or declined")
    genders = [g.value for g in final.genders]
    if body.gender not in genders:
        raise FieldError("gender", f"one of {', '.join(genders)}")
    # The session's robots, each once (a between-subject session shows one robot every block).
    colors = list(dict.fromkeys(sess.assignment.robot_colors)) if sess.assignment else []
    for name in ("rank_anticipation", "rank_logic"):
        ranking = getattr(body, name)
        if sorted(ranking) != sorted(colors):
            raise FieldError(
                name, f"must be a permutation of this session's robots: {', '.join(colors)}"
            )

    def insert(now: datetime) -> None:
        db.add(
            FinalQuestionnaire(
                client_id=client_id,
                session_id=sess.id,
                age=body.age,
                age_declined=body.age_declined,
                gender=body.gender,
                gender_self_description=body.gender_self_description,
                rank_anticipation=list(body.rank_anticipation),
                rank_logic=list(body.rank_logic),
                comments=body.comments,
                payload_hash=payload_hash(payload),
                received_at=now,
            )
        )

    return _idempotent(
        db,
        sess,
        endpoint="final",
        natural_key="final questionnaire",
        payload=payload,
        by_client_id=lambda: db.scalars(
            select(FinalQuestionnaire).where(FinalQuestionnaire.client_id == client_id)
        ).one_or_none(),
        by_natural_key=lambda: db.scalars(
            select(FinalQuestionnaire).where(FinalQuestionnaire.session_id == sess.id)
        ).one_or_none(),
        stored_hash=lambda row: row.payload_hash,
        check_new=lambda: check_open(sess, "final questionnaire"),
        insert=insert,
    )


def complete(db: Session, runtime: StudyRuntime, sess: ParticipantSession) -> dict[str, str | None]:
    check_writable(sess)
    if sess.status != SessionStatus.COMPLETED:
        missing = missing_responses(db, sess)
        # A pilot may skip mazes (its pilot bar): their steps stay unanswered. Never a real run.
        steps_missing = bool(missing["steps"]) and not sess.pilot
        if missing["consent"] or steps_missing or missing["questionnaires"] or missing["final"]:
            db.rollback()
            raise Incomplete(missing)
        fixed = runtime.config.study.completion_code
        sess.status = SessionStatus.COMPLETED
        sess.completed_at = utcnow()
        sess.completion_code = fixed or secrets.token_hex(4).upper()
        log.info("session %s completed", sess.public_id)
        just_completed = not sess.pilot
    else:
        just_completed = False
    touch(sess)
    db.commit()
    if just_completed:  # once per session, after its commit: the cap may close the study
        try:
            catalog.close_if_full(db, runtime.config_id, runtime.config.study.max_participants)
        except SQLAlchemyError:  # the completion stands; the next one checks the cap again
            db.rollback()
            log.exception("study %s: the participant cap could not be checked", runtime.config_id)
    return {
        "completion_code": sess.completion_code,
        "redirect_url": redirect_url(runtime, sess.completion_code),
    }

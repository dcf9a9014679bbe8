"""Every participant-side SQL statement but the prediction hot path's (server/predictions.py).
Routes call these; nothing else does.

Every write runs as an operation of server/writer.py, which commits them in batches (group
commit): predictions as PredictionOp (Core, the DBAPI cursor), the others as ORM functions of a
Session that works inside its own savepoint (writer.session_op). Reads use read sessions.
Idempotency, the same for both (stored_verdict): a stored row with the same client_id and the
same payload hash is answered with its original acknowledgement; any other row under the same
client_id or natural key is a conflict (409, the refused payload kept in submission_conflicts).
The UNIQUE constraints are the final guard: an IntegrityError from a concurrent retry is resolved
by looking again, exactly as for a duplicate.
"""

from __future__ import annotations

import hashlib
import json
import logging
import secrets
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import TYPE_CHECKING, Any

from sqlalchemy import (
    func,
    select,
    text,
)
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, joinedload

from server.assignment import plan
from server.models import (
    Assignment,
    FinalQuestionnaire,
    PageEvent,
    Participant,
    Prediction,
    QuestionnaireResponse,
    Study,
    StudySession,
    SubmissionConflict,
    Trajectory,
    as_utc,
    utcnow,
)
from server.runtime import StudyRuntime
from server.schemas import EventIn, FinalIn, QuestionnaireIn

if TYPE_CHECKING:
    from server.predictions import HotPathCache, HotSession

log = logging.getLogger(__name__)

# ---- errors the routes turn into responses ----------------------------------------------------


class StoreError(Exception):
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


class Unauthorized(StoreError):
    status_code = 401


class Forbidden(StoreError):
    status_code = 403


class Incomplete(StoreError):
    """409 from /api/complete: what is still missing."""

    status_code = 409

    def __init__(self, missing: dict[str, Any]) -> None:
        super().__init__("the study is not finished: some responses are missing")
        self.missing = missing


class StudyVersionConflict(Exception):
    """The config id already has participants under different content: bump its version."""


# ---- helpers -----------------------------------------------------------------------------------


def iso(dt: datetime) -> str:
    """UTC ISO 8601 with microseconds, the same string for a fresh value and one read back
    (SQLite returns naive datetimes, PostgreSQL returns them in the connection's time zone)."""
    aware = as_utc(dt)
    assert aware is not None
    return aware.astimezone(UTC).isoformat(timespec="microseconds")


def hash_token(token: str) -> str:
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def new_token() -> str:
    return secrets.token_urlsafe(32)


def payload_hash(payload: dict[str, Any]) -> str:
    blob = json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class Ack:
    client_id: str
    received_at: str

    def as_dict(self) -> dict[str, str]:
        return {"client_id": self.client_id, "received_at": self.received_at}


# ---- the study row -----------------------------------------------------------------------------


def record_study(
    db: Session, *, config_id: str, content_hash: str, config_text: str, solver_version: str
) -> int:
    """The studies row of this config; refuses a changed file under an id that already has data."""
    same = db.scalars(select(Study).where(Study.config_id == config_id)).all()
    for study in same:
        if study.content_hash == content_hash:
            return study.id
    for study in same:
        n = db.scalar(
            select(func.count()).select_from(Participant).where(Participant.study_id == study.id)
        )
        if n:
            raise StudyVersionConflict(
                f"study config id {config_id!r} already has {n} participant(s) under different "
                f"content (sha256 {study.content_hash[:12]}…); never edit a config once data "
                'exists: bump its version (e.g. study.id = "...-v2")'
            )
    study = Study(
        config_id=config_id,
        content_hash=content_hash,
        config_text=config_text,
        solver_version=solver_version,
    )
    db.add(study)
    try:
        db.commit()
    except IntegrityError:  # another worker recorded it first
        db.rollback()
        return db.scalars(
            select(Study.id).where(Study.config_id == config_id, Study.content_hash == content_hash)
        ).one()
    return study.id


# ---- sessions and entry ------------------------------------------------------------------------


def session_by_token(db: Session, token: str) -> StudySession | None:
    return db.scalars(
        select(StudySession)
        .options(joinedload(StudySession.participant), joinedload(StudySession.assignment))
        .where(StudySession.token_hash == hash_token(token))
    ).one_or_none()


def participant_session(db: Session, runtime: StudyRuntime, token: str | None) -> StudySession:
    """The session of a pl_session cookie (looked up by its SHA-256) in this study, else 401."""
    sess = session_by_token(db, token) if token else None
    if sess is None or sess.participant.study_id != runtime.study_id:
        raise Unauthorized("no valid study session: open the study link again")
    return sess


def touch(sess: StudySession) -> None:
    sess.last_seen_at = utcnow()


@dataclass(frozen=True)
class EntryIds:
    external_id: str | None
    prolific_pid: str | None
    prolific_study_id: str | None
    prolific_session_id: str | None
    user_agent: str | None


def enter(
    db: Session, runtime: StudyRuntime, ids: EntryIds, cookie_token: str | None
) -> tuple[StudySession, str | None]:
    """Resolve GET / (docs/api.md "Identity"): (session, new cookie token or None to keep it)."""
    study = runtime.config.study
    current = session_by_token(db, cookie_token) if cookie_token else None
    if current is not None and current.participant.study_id != runtime.study_id:
        current = None
    if current is not None and ids.external_id in (None, current.participant.external_id):
        touch(current)
        db.commit()
        return current, None

    external_id = ids.external_id
    if external_id is None:
        if study.require_participant_id:
            raise FieldError("participant", "this study needs a participant id in the link")
        external_id = f"anon-{uuid.uuid4()}"

    for attempt in range(2):
        participant = db.scalars(
            select(Participant).where(
                Participant.study_id == runtime.study_id, Participant.external_id == external_id
            )
        ).one_or_none()
        if participant is not None:
            latest = db.scalars(
                select(StudySession)
                .where(StudySession.participant_id == participant.id)
                .order_by(StudySession.id.desc())
                .limit(1)
            ).one_or_none()
            if latest is not None and (latest.status == "in_progress" or not study.allow_repeat):
                if not study.resume_by_participant_id:
                    raise Forbidden("this participant id already has a session in another browser")
                token = new_token()
                latest.token_hash = hash_token(token)
                touch(latest)
                db.commit()
                log.info("session %s resumed by participant id (new token)", latest.public_id)
                return latest, token
        try:
            sess, token = _create_session(db, runtime, participant, external_id, ids)
            db.commit()
            return sess, token
        except IntegrityError:
            # The same external id arrived twice at once: the other request created it; resume it.
            db.rollback()
            if attempt:
                raise
    raise AssertionError("unreachable")


def _order_counts(db: Session, runtime: StudyRuntime) -> list[int]:
    study = runtime.config.study
    q = (
        select(Assignment.order_index, func.count())
        .join(StudySession, StudySession.id == Assignment.session_id)
        .join(Participant, Participant.id == StudySession.participant_id)
        .where(Participant.study_id == runtime.study_id)
    )
    if study.order_balance == "completed":
        q = q.where(StudySession.status == "completed")
    elif study.order_balance == "completed_or_active":
        cutoff = utcnow() - timedelta(minutes=study.abandon_after_minutes)
        q = q.where(
            (StudySession.status == "completed")
            | ((StudySession.status == "in_progress") & (StudySession.last_seen_at >= cutoff))
        )
    counts = [0] * len(runtime.policy_orders)
    for index, n in db.execute(q.group_by(Assignment.order_index)):
        if 0 <= index < len(counts):
            counts[index] = n
    return counts


def _create_session(
    db: Session,
    runtime: StudyRuntime,
    participant: Participant | None,
    external_id: str,
    ids: EntryIds,
) -> tuple[StudySession, str]:
    """Participant (if new) + session + assignment + every trajectory, flushed together."""
    study = runtime.config.study
    if db.get_bind().dialect.name == "postgresql":
        # Serialise assignments per study so that two concurrent entries see each other's order.
        db.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": 7_100_000 + runtime.study_id})
    if participant is None:
        participant = Participant(
            study_id=runtime.study_id,
            external_id=external_id,
            prolific_pid=ids.prolific_pid,
            prolific_study_id=ids.prolific_study_id,
        )
        db.add(participant)
        db.flush()
    token = new_token()
    seed = secrets.randbits(63)
    practice = None
    if runtime.practice_maze is not None and runtime.practice_policy is not None:
        practice = (
            runtime.practice_maze,
            runtime.practice_policy,
            study.practice.max_moves,
            study.practice.robot_color,
        )
    p = plan(
        seed=seed,
        order_counts=_order_counts(db, runtime),
        policy_orders=runtime.policy_orders,
        test_mazes=runtime.test_mazes,
        fixed_positions=study.fixed_positions,
        robot_colors=study.robot_colors,
        shuffle_colors=study.shuffle_colors,
        bias_orders=runtime.bias_orders,
        bias_sampling=study.bias_sampling,
        solutions=runtime.solutions,
        max_moves=study.max_moves,
        practice=practice,
    )
    now = utcnow()
    sess = StudySession(
        public_id=str(uuid.uuid4()),
        participant_id=participant.id,
        token_hash=hash_token(token),
        status="in_progress",
        prolific_session_id=ids.prolific_session_id,
        user_agent=(ids.user_agent or "")[:500] or None,
        started_at=now,
        last_seen_at=now,
    )
    db.add(sess)
    db.flush()
    db.add(
        Assignment(
            session_id=sess.id,
            order_index=p.order_index,
            policy_order=p.policy_order,
            maze_orders=p.maze_orders,
            robot_colors=p.robot_colors,
            seed=p.seed,
        )
    )
    db.add_all(
        Trajectory(
            session_id=sess.id,
            phase=t.phase,
            block=t.block,
            maze_position=t.maze_position,
            maze=t.maze,
            policy=t.policy,
            bias_order=t.bias_order,
            robot_color=t.robot_color,
            cells=t.cells,
            actions=t.actions,
        )
        for t in p.trials
    )
    db.flush()
    log.info(
        "new session %s for %s: order %d %s",
        sess.public_id,
        external_id,
        p.order_index,
        p.policy_order,
    )
    return sess, token


# ---- reading the state -------------------------------------------------------------------------


def _trajectories(db: Session, sess: StudySession) -> list[Trajectory]:
    return list(
        db.scalars(
            select(Trajectory)
            .where(Trajectory.session_id == sess.id)
            .order_by(Trajectory.block, Trajectory.maze_position)
        )
    )


def _answered(db: Session, sess: StudySession) -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    rows = db.execute(
        select(Prediction.trajectory_id, Prediction.step)
        .where(Prediction.session_id == sess.id)
        .order_by(Prediction.step)
    )
    for traj_id, step in rows:
        out.setdefault(traj_id, []).append(step)
    return out


def _questionnaire_blocks(db: Session, sess: StudySession) -> list[int]:
    return list(
        db.scalars(
            select(QuestionnaireResponse.block)
            .where(QuestionnaireResponse.session_id == sess.id)
            .order_by(QuestionnaireResponse.block)
        )
    )


def _final_done(db: Session, sess: StudySession) -> bool:
    return (
        db.scalar(select(FinalQuestionnaire.id).where(FinalQuestionnaire.session_id == sess.id))
        is not None
    )


def redirect_url(runtime: StudyRuntime, code: str | None) -> str | None:
    template = runtime.config.study.completion_redirect
    if not template or not code:
        return None
    return template.replace("{code}", code)


def session_state(
    db: Session, runtime: StudyRuntime, sess: StudySession, cache: HotPathCache | None = None
) -> dict[str, Any]:
    """GET /api/session: everything the client needs to rebuild its screen (no policy names).

    With `cache`, the trajectories read here are handed to the prediction path too: it would
    otherwise read them again at the participant's first prediction."""
    study = runtime.config.study
    texts = study.texts
    trajectories = _trajectories(db, sess)
    if cache is not None:
        cache.remember(
            sess.token_hash,
            sess.id,
            sess.public_id,
            ((t.id, t.block, t.maze_position, t.cells, t.actions) for t in trajectories),
        )
    answered = _answered(db, sess)
    colors_used = sorted({t.robot_color for t in trajectories})
    trials = [
        {
            "phase": t.phase,
            "block": t.block,
            "maze_position": t.maze_position,
            "maze": t.maze,
            "robot_color": t.robot_color,
            "layout": list(runtime.grids[t.maze].rows),
            "cells": t.cells,
            "actions": t.actions,
            "answered": answered.get(t.id, []),
        }
        for t in trajectories
    ]
    total = sum(len(t.actions) for t in trajectories)
    # No touch here: this is a read (a read session); GET / and every write keep last_seen_at.
    return {
        "session_id": sess.public_id,
        "status": sess.status,
        "consented": sess.consented,
        "protocol": {
            "title": study.title,
            "consent_html": texts.consent_html,
            "instructions_html": texts.instructions_html,
            "practice_intro_html": texts.practice_intro_html,
            "test_intro_html": texts.test_intro_html,
            "block_intro_html": texts.block_intro_html,
            "questionnaire_intro_html": texts.questionnaire_intro_html,
            "final_intro_html": texts.final_intro_html,
            "completion_html": texts.completion_html,
            "move_delay_ms": study.move_delay_ms,
            "feedback": study.feedback,
            "fullscreen": study.fullscreen,
            "likert_labels": list(study.questionnaire.likert_labels),
            "items": [{"name": i.name, "text": i.text} for i in study.questionnaire.items],
            "genders": [{"value": g.value, "label": g.label} for g in study.final.genders],
            "self_describe_value": study.final.self_describe_value,
            "age_min": study.final.age_min,
            "age_max": study.final.age_max,
            "rank_anticipation_prompt": study.final.rank_anticipation_prompt,
            "rank_logic_prompt": study.final.rank_logic_prompt,
            "robot_colors": list(sess.assignment.robot_colors) if sess.assignment else [],
            "colors": {c: study.colors[c] for c in colors_used if c in study.colors},
        },
        "trials": trials,
        "questionnaires_done": _questionnaire_blocks(db, sess),
        "final_done": _final_done(db, sess),
        "completion_code": sess.completion_code if sess.status == "completed" else None,
        "redirect_url": redirect_url(runtime, sess.completion_code)
        if sess.status == "completed"
        else None,
        "progress": {"answered": sum(len(v) for v in answered.values()), "total": total},
    }


# ---- writes ------------------------------------------------------------------------------------


def check_writable(sess: StudySession | HotSession) -> None:
    if sess.status == "withdrawn":
        raise Forbidden("this session was withdrawn; nothing more is recorded")


def check_open(sess: StudySession | HotSession, what: str) -> None:
    """New rows (not retries of stored ones) need consent and an unfinished session."""
    if not sess.consented:
        raise Conflict(f"consent is not recorded yet; {what} refused")
    if sess.status != "in_progress":
        raise Conflict(f"the session is {sess.status}; {what} refused")


def _conflict(
    db: Session,
    sess: StudySession,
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


def stored_verdict(
    *,
    by_client_id: Callable[[], Any],
    by_natural_key: Callable[[], Any] | None,
    client_id: str,
    session_id: int,
    submitted_hash: str,
    stored_hash: Callable[[Any], str],
    natural_key: str,
) -> Ack | str | None:
    """What a submission is, given the rows already stored (the lookups run in this order):
    a retry (its original Ack), a conflict (the 409's message) or new (None)."""
    row = by_client_id()
    if row is None and by_natural_key is not None:
        # Under READ COMMITTED a concurrent retry can commit between the two lookups, so the
        # row found by natural key may be this very submission: compare its client_id too.
        row = by_natural_key()
        if row is not None and row.client_id != client_id:
            return f"another response is already stored for {natural_key}"
    if row is None:
        return None
    if row.session_id == session_id and stored_hash(row) == submitted_hash:
        return Ack(row.client_id, iso(row.received_at))
    return "this client_id is already stored with another payload"


def _idempotent(
    db: Session,
    sess: StudySession,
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


def record_consent(db: Session, sess: StudySession) -> dict[str, str]:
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


def record_event(db: Session, sess: StudySession, body: EventIn) -> Ack:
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


def _n_blocks(sess: StudySession) -> int:
    return len(sess.assignment.policy_order) if sess.assignment else 0


def record_questionnaire(db: Session, sess: StudySession, body: QuestionnaireIn) -> Ack:
    check_writable(sess)
    payload = body.model_dump(mode="json")
    payload["client_id"] = client_id = body.client_id.lower()
    n = _n_blocks(sess)
    if not 1 <= body.block <= n:
        raise FieldError("block", f"block {body.block} is not a block of this session (1..{n})")
    assignment = sess.assignment
    assert assignment is not None

    def insert(now: datetime) -> None:
        db.add(
            QuestionnaireResponse(
                client_id=client_id,
                session_id=sess.id,
                block=body.block,
                policy=assignment.policy_order[body.block - 1],
                robot_color=assignment.robot_colors[body.block - 1],
                anticipation=body.anticipation,
                logic=body.logic,
                surprise=body.surprise,
                payload_hash=payload_hash(payload),
                received_at=now,
            )
        )

    return _idempotent(
        db,
        sess,
        endpoint="questionnaire",
        natural_key=f"questionnaire block={body.block}",
        payload=payload,
        by_client_id=lambda: db.scalars(
            select(QuestionnaireResponse).where(QuestionnaireResponse.client_id == client_id)
        ).one_or_none(),
        by_natural_key=lambda: db.scalars(
            select(QuestionnaireResponse).where(
                QuestionnaireResponse.session_id == sess.id,
                QuestionnaireResponse.block == body.block,
            )
        ).one_or_none(),
        stored_hash=lambda row: row.payload_hash,
        check_new=lambda: check_open(sess, "questionnaire"),
        insert=insert,
    )


def record_final(db: Session, runtime: StudyRuntime, sess: StudySession, body: FinalIn) -> Ack:
    check_writable(sess)
    final = runtime.config.study.final
    payload = body.model_dump(mode="json")
    payload["client_id"] = client_id = body.client_id.lower()
    if body.age is not None and not final.age_min <= body.age <= final.age_max:
        raise FieldError("age", f"an integer {final.age_min}..{final.age_max}, or declined")
    genders = [g.value for g in final.genders]
    if body.gender not in genders:
        raise FieldError("gender", f"one of {', '.join(genders)}")
    colors = list(sess.assignment.robot_colors) if sess.assignment else []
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


def missing_responses(db: Session, sess: StudySession) -> dict[str, Any]:
    """What /api/complete still waits for; empty lists and False everywhere when done."""
    answered = _answered(db, sess)
    steps = []
    for t in _trajectories(db, sess):
        done = set(answered.get(t.id, []))
        todo = [s for s in range(len(t.actions)) if s not in done]
        if todo:
            steps.append({"block": t.block, "maze_position": t.maze_position, "steps": todo})
    blocks = set(_questionnaire_blocks(db, sess))
    return {
        "consent": not sess.consented,
        "steps": steps,
        "questionnaires": [b for b in range(1, _n_blocks(sess) + 1) if b not in blocks],
        "final": not _final_done(db, sess),
    }


def complete(db: Session, runtime: StudyRuntime, sess: StudySession) -> dict[str, str | None]:
    check_writable(sess)
    if sess.status != "completed":
        missing = missing_responses(db, sess)
        if missing["consent"] or missing["steps"] or missing["questionnaires"] or missing["final"]:
            db.rollback()
            raise Incomplete(missing)
        fixed = runtime.config.study.completion_code
        sess.status = "completed"
        sess.completed_at = utcnow()
        sess.completion_code = fixed or secrets.token_hex(4).upper()
        log.info("session %s completed", sess.public_id)
    touch(sess)
    db.commit()
    return {
        "completion_code": sess.completion_code,
        "redirect_url": redirect_url(runtime, sess.completion_code),
    }

"""Every participant-side SQL statement. Routes call these; nothing else does.

Every write runs as an operation of server/writer.py, which commits them in batches (group
commit): predictions as PredictionOp (Core, the DBAPI cursor), the others as ORM functions of a
Session that works inside its own savepoint (writer.session_op). Reads use read sessions.
Idempotency: a
stored row with the same client_id and the same payload hash is answered with its original
acknowledgement; any other row under the same client_id or natural key is a conflict (409, the
refused payload kept in submission_conflicts). The UNIQUE constraints are the final guard: an
IntegrityError from a concurrent retry is resolved by looking again, exactly as for a duplicate.
"""

from __future__ import annotations

import hashlib
import json
import logging
import secrets
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any, cast

from sqlalchemy import (
    Connection,
    Table,
    bindparam,
    func,
    insert,
    literal_column,
    select,
    text,
    update,
)
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, joinedload

from server import dbapi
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
from server.schemas import EventIn, FinalIn, PredictionIn, QuestionnaireIn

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


def _check_writable(sess: StudySession | HotSession) -> None:
    if sess.status == "withdrawn":
        raise Forbidden("this session was withdrawn; nothing more is recorded")


def _check_open(sess: StudySession | HotSession, what: str) -> None:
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
        row = by_client_id()
        if row is None and by_natural_key is not None:
            # Under READ COMMITTED a concurrent retry can commit between the two lookups, so the
            # row found by natural key may be this very submission: compare its client_id too.
            row = by_natural_key()
            if row is not None and row.client_id != client_id:
                raise _conflict(
                    db,
                    sess,
                    endpoint,
                    natural_key,
                    client_id,
                    payload,
                    f"another response is already stored for {natural_key}",
                )
        if row is None:
            return None
        if row.session_id == sess.id and stored_hash(row) == h:
            return Ack(row.client_id, iso(row.received_at))
        raise _conflict(
            db,
            sess,
            endpoint,
            natural_key,
            client_id,
            payload,
            "this client_id is already stored with another payload",
        )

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
    _check_writable(sess)
    if sess.consented_at is None:
        sess.consented_at = utcnow()
    touch(sess)
    db.commit()
    return {"consented_at": iso(sess.consented_at)}


# ---- the prediction hot path (run by server/writer.py, one batch per transaction) ---------------

# last_seen_at only feeds "abandoned" (minutes) and the admin's lists: 10 s of grain is plenty, and
# it spares one UPDATE per prediction.
TOUCH_EVERY_S = 10.0

_sessions = cast(Table, StudySession.__table__)
_participants = cast(Table, Participant.__table__)
_trajectories_t = cast(Table, Trajectory.__table__)
_predictions = cast(Table, Prediction.__table__)
_conflicts = cast(Table, SubmissionConflict.__table__)


@dataclass(frozen=True)
class HotSession:
    """The columns of a session the prediction path checks when a row is refused."""

    id: int
    public_id: str
    status: str
    consented: bool


@dataclass(frozen=True)
class CachedTrajectory:
    id: int
    cells: tuple[str, ...]
    actions: tuple[str, ...]


@dataclass(frozen=True)
class HotTarget:
    """Where a session's predictions for one maze go: found once, then kept in memory."""

    session_id: int
    session_public_id: str
    trajectory: CachedTrajectory


class HotPathCache:
    """What the prediction path keeps in memory: filled by the writer thread and by
    GET /api/session (remember), read by the writer thread. No lock: see remember().

    Trajectories never change once created, so where a token's predictions for a maze go is
    cached, under the token's hash. The session's state is not: the insert itself checks, in its
    WHERE, that the session still has this token and is open (a withdrawal or a completion counts
    from the next request), and a refused row takes the full path. The integer ids are only used
    together with the token, so an id SQLite hands out again after a deletion cannot match.
    """

    MAX_TARGETS = 200_000

    def __init__(self) -> None:
        self.targets: dict[tuple[str, int, int], HotTarget] = {}
        self.touched: dict[str, float] = {}  # session public id -> monotonic time of last touch

    def remember(
        self,
        token_hash: str,
        session_id: int,
        session_public_id: str,
        trajectories: Iterable[tuple[int, int, int, Sequence[str], Sequence[str]]],
    ) -> None:
        """Where each maze's predictions go, from (id, block, maze_position, cells, actions) rows.

        Also called by GET /api/session, which reads them anyway, from the request's thread: each
        dict assignment is atomic, so the writer thread sees a whole entry or none.
        """
        if len(self.targets) >= self.MAX_TARGETS:
            self.targets.clear()
        for traj_id, block, position, cells, actions in trajectories:
            trajectory = CachedTrajectory(traj_id, tuple(cells), tuple(actions))
            self.targets[(token_hash, block, position)] = HotTarget(
                session_id, session_public_id, trajectory
            )


_SELECT_HOT_SESSION = (
    select(
        _sessions.c.id,
        _sessions.c.public_id,
        _sessions.c.status,
        _sessions.c.consented_at.is_not(None),
    )
    .join(_participants, _participants.c.id == _sessions.c.participant_id)
    .where(
        _sessions.c.token_hash == bindparam("token_hash"),
        _participants.c.study_id == bindparam("study_id"),
    )
)
# Every column but session_id comes from the request; session_id is the session's own, and the
# row is inserted only while that session has this token, consent and status in_progress.
_PREDICTION_VALUES = (
    "client_id", "trajectory_id", "step", "cell", "predicted_action", "robot_action", "correct",
    "rt_ms", "onset_ts", "key_ts", "time_origin", "early_presses", "payload_hash", "received_at",
)  # fmt: skip


def _insert_prediction(dialect: Any) -> Any:
    """INSERT INTO predictions (...) SELECT :values..., sessions.id FROM sessions WHERE the session
    is this token's and open, skipping a row a UNIQUE constraint refuses (ON CONFLICT DO NOTHING)
    instead of raising: on PostgreSQL an error would abort the transaction, so every insert would
    need a savepoint, two more round trips. rowcount 1: stored; 0: take the full path."""
    s = _sessions.c
    values = [bindparam(name, type_=_predictions.c[name].type) for name in _PREDICTION_VALUES]
    rows = select(*values, s.id).where(
        s.id == bindparam("target_session_id"),
        s.token_hash == bindparam("token_hash"),
        s.status == literal_column("'in_progress'"),
        s.consented_at.is_not(None),
    )
    statement = dbapi.insert_or_ignore(dialect, _predictions).from_select(
        [*_PREDICTION_VALUES, "session_id"], rows
    )
    # PostgreSQL runs a batch's rows as one pipelined executemany, whose RETURNING says which
    # were stored (dbapi.CompiledStatement.inserted_each).
    return statement.returning(_predictions.c.id) if dialect.name == "postgresql" else statement


@dataclass(frozen=True)
class _HotStatements:
    """The statements of the prediction path, compiled once per dialect (server/dbapi.py)."""

    select_session: dbapi.CompiledStatement
    insert_prediction: dbapi.CompiledStatement


_hot_statements_by_dialect: dict[tuple[str, str], _HotStatements] = {}


def _hot_statements(conn: Connection) -> _HotStatements:
    key = (conn.dialect.name, conn.dialect.driver)
    hot = _hot_statements_by_dialect.get(key)
    if hot is None:
        hot = _hot_statements_by_dialect[key] = _HotStatements(
            dbapi.CompiledStatement(_SELECT_HOT_SESSION, conn.dialect),
            dbapi.CompiledStatement(_insert_prediction(conn.dialect), conn.dialect),
        )
    return hot


def _hot_session(
    cur: Any, hot: _HotStatements, runtime: StudyRuntime, token_hash: str
) -> HotSession:
    values = {"token_hash": token_hash, "study_id": runtime.study_id}
    row = hot.select_session.execute(cur, values).fetchone()
    if row is None:
        raise Unauthorized("no valid study session: open the study link again")
    session_id, public_id, status, consented = row
    return HotSession(session_id, public_id, status, bool(consented))


def _hot_target(
    conn: Connection, cache: HotPathCache, sess: HotSession, token_hash: str, body: PredictionIn
) -> HotTarget:
    """The maze's target, after caching every maze of the session (one query, not one per maze)."""
    t = _trajectories_t.c
    rows = conn.execute(
        select(t.id, t.block, t.maze_position, t.cells, t.actions).where(t.session_id == sess.id)
    ).all()
    cache.remember(token_hash, sess.id, sess.public_id, rows)
    target = cache.targets.get((token_hash, body.block, body.maze_position))
    if target is not None:
        return target
    if all(row.block != body.block for row in rows):
        raise FieldError("block", f"block {body.block} is not a block of this session")
    raise FieldError(
        "maze_position", f"block {body.block} has no maze at position {body.maze_position}"
    )


def _hot_touch(
    conn: Connection, cache: HotPathCache, targets: Iterable[HotTarget], now: datetime
) -> None:
    """last_seen_at = now for those sessions not touched in the last TOUCH_EVERY_S, in one UPDATE
    (at the start of a phase every session is due at once: one statement each made a burst)."""
    # If the batch then fails to commit, this touch is lost: the next one lands TOUCH_EVERY_S later.
    clock = time.monotonic()
    due: dict[str, int] = {}
    for target in targets:
        key = target.session_public_id
        if clock - cache.touched.get(key, -TOUCH_EVERY_S) >= TOUCH_EVERY_S:
            due[key] = target.session_id
    if not due:
        return
    conn.execute(
        update(_sessions).where(_sessions.c.id.in_(list(due.values()))).values(last_seen_at=now)
    )
    for key in due:
        cache.touched[key] = clock


class PredictionOp:
    """POST /api/predictions as a writer operation: Ack, or a Conflict to answer with (its
    submission_conflicts row is written, so it is returned, not raised: raising would roll it back).
    401/403/422 and the 409 of a closed session are raised (nothing to keep).

    The common case needs one statement, the insert, which itself checks the session (see
    _insert_prediction), and the writer runs those of a whole batch together (`group`). Only the
    first prediction of a maze, or a refused row, takes the full path (`__call__`).
    """

    def __init__(
        self, runtime: StudyRuntime, cache: HotPathCache, token: str, body: PredictionIn
    ) -> None:
        self.runtime = runtime
        self.cache = cache
        self.body = body
        self.payload = body.model_dump(mode="json")
        self.payload["client_id"] = self.client_id = body.client_id.lower()
        self.payload_hash = payload_hash(self.payload)
        self.token_hash = hash_token(token)

    @property
    def natural_key(self) -> str:
        """For a 409 only: not built on the common path."""
        b = self.body
        return f"block={b.block} maze_position={b.maze_position} step={b.step}"

    def target(self) -> HotTarget | None:
        return self.cache.targets.get((self.token_hash, self.body.block, self.body.maze_position))

    def row(self, target: HotTarget, now: datetime) -> dict[str, Any]:
        """The insert's parameters (step already checked against the trajectory)."""
        body, traj = self.body, target.trajectory
        robot_action = traj.actions[body.step]
        return dict(
            target_session_id=target.session_id,
            token_hash=self.token_hash,
            client_id=self.client_id,
            trajectory_id=traj.id,
            step=body.step,
            cell=traj.cells[body.step],
            predicted_action=body.key,
            robot_action=robot_action,
            correct=body.key == robot_action,
            rt_ms=body.rt_ms,
            onset_ts=body.onset_ts,
            key_ts=body.key_ts,
            time_origin=body.time_origin,
            early_presses=body.early_presses,
            payload_hash=self.payload_hash,
            received_at=now,
        )

    @staticmethod
    def group(conn: Connection, ops: list[PredictionOp]) -> list[Ack | None]:
        """The common case of several predictions at once: an Ack for each row stored, None for
        each op the writer must run itself (no cached target, a step out of range, or refused)."""
        hot = _hot_statements(conn)
        now = utcnow()
        ready: list[tuple[int, HotTarget]] = []
        for i, op in enumerate(ops):
            target = op.target()
            if target is not None and op.body.step < len(target.trajectory.actions):
                ready.append((i, target))
        rows = [ops[i].row(target, now) for i, target in ready]
        stored = hot.insert_prediction.inserted_each(dbapi.cursor(conn), rows)
        results: list[Ack | None] = [None] * len(ops)
        received_at = iso(now)
        touched: dict[int, tuple[HotPathCache, list[HotTarget]]] = {}
        for (i, target), ok in zip(ready, stored, strict=True):
            if ok:
                results[i] = Ack(ops[i].client_id, received_at)
                touched.setdefault(id(ops[i].cache), (ops[i].cache, []))[1].append(target)
        for cache, targets in touched.values():  # one cache, the app's, outside of tests
            _hot_touch(conn, cache, targets, now)
        return results

    def __call__(self, conn: Connection) -> Ack | Conflict:
        hot = _hot_statements(conn)
        cur = dbapi.cursor(conn)
        body = self.body
        target = self.target()
        if target is None:
            sess = _hot_session(cur, hot, self.runtime, self.token_hash)
            _check_writable(sess)
            target = _hot_target(conn, self.cache, sess, self.token_hash, body)
        traj = target.trajectory
        n_steps = len(traj.actions)
        if body.step >= n_steps:
            raise FieldError(
                "step", f"step {body.step} is outside this trajectory (steps 0..{n_steps - 1})"
            )
        now = utcnow()
        result: Ack | Conflict | None
        if hot.insert_prediction.inserted_each(cur, [self.row(target, now)]) == [True]:
            result = Ack(self.client_id, iso(now))
        else:
            # Refused: a retry or a conflict (UNIQUE), or the session is closed, withdrawn or no
            # longer this token's. A retry of a stored row still gets its acknowledgement.
            sess = _hot_session(cur, hot, self.runtime, self.token_hash)
            _check_writable(sess)
            result = self._existing(conn, sess, traj, now)
            if result is None:
                _check_open(sess, "prediction")
                raise RuntimeError(f"prediction {self.client_id}: refused, yet no row holds it")
        _hot_touch(conn, self.cache, [target], now)
        return result

    def _existing(
        self, conn: Connection, sess: HotSession, traj: CachedTrajectory, now: datetime
    ) -> Ack | Conflict | None:
        p = _predictions.c
        columns = (p.client_id, p.session_id, p.payload_hash, p.received_at)
        row = conn.execute(select(*columns).where(p.client_id == self.client_id)).first()
        if row is None:
            # Under READ COMMITTED a concurrent retry can commit between the two lookups, so the
            # row found by natural key may be this very submission: compare its client_id too.
            row = conn.execute(
                select(*columns).where(p.trajectory_id == traj.id, p.step == self.body.step)
            ).first()
            if row is not None and row.client_id != self.client_id:
                return self._conflict(
                    conn, sess, f"another response is already stored for {self.natural_key}", now
                )
        if row is None:
            return None
        if row.session_id == sess.id and row.payload_hash == self.payload_hash:
            return Ack(row.client_id, iso(row.received_at))
        message = "this client_id is already stored with another payload"
        return self._conflict(conn, sess, message, now)

    def _conflict(
        self, conn: Connection, sess: HotSession, message: str, now: datetime
    ) -> Conflict:
        conn.execute(
            insert(_conflicts).values(
                session_id=sess.id,
                endpoint="predictions",
                natural_key=self.natural_key,
                client_id=self.client_id,
                payload=json.dumps(self.payload, sort_keys=True),
                received_at=now,
            )
        )
        log.warning(
            "409 predictions %s (session %s): %s", self.natural_key, sess.public_id, message
        )
        return Conflict(message)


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
    _check_writable(sess)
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
    _check_writable(sess)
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
        check_new=lambda: _check_open(sess, "questionnaire"),
        insert=insert,
    )


def record_final(db: Session, runtime: StudyRuntime, sess: StudySession, body: FinalIn) -> Ack:
    _check_writable(sess)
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
        check_new=lambda: _check_open(sess, "final questionnaire"),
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
    _check_writable(sess)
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

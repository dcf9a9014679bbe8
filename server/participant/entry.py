"""Entry: GET / resolves the link's ids and the cookie to a stored session to resume, else the
page gets an entry token and nothing is stored; POST /api/consent with that token creates the
participant, the session, its assignment and every trial in one transaction (docs/api.md
"Identity")."""

from __future__ import annotations

import logging
import secrets
import uuid
from dataclasses import dataclass
from datetime import timedelta

from sqlalchemy import false, func, select, text
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.clock import iso, utcnow
from server.db.models import (
    Assignment,
    Participant,
    ParticipantSession,
    SessionStatus,
    Trial,
)
from server.errors import Conflict, Forbidden
from server.participant.gates import check_writable
from server.participant.links import EntryTicket
from server.participant.sessions import session_by_token, touch
from server.study.assignment import plan
from server.study.design import latin_rows
from server.study.runtime import StudyRuntime, max_test_moves
from server.tokens import hash_token, new_token

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EntryIds:
    external_id: str | None
    prolific_pid: str | None
    prolific_study_id: str | None
    prolific_session_id: str | None
    user_agent: str | None
    pilot: bool = False


def _latest_session(
    db: Session, runtime: StudyRuntime, external_id: str
) -> ParticipantSession | None:
    """The participant's session that a new arrival with this id must resume, if any: the one in
    progress, or (with allow_repeat = false) the last one whatever its status."""
    participant_id = db.scalar(
        select(Participant.id).where(
            Participant.study_id == runtime.study_id, Participant.external_id == external_id
        )
    )
    if participant_id is None:
        return None
    latest = db.scalars(
        select(ParticipantSession)
        .where(ParticipantSession.participant_id == participant_id)
        .order_by(ParticipantSession.id.desc())
        .limit(1)
    ).one_or_none()
    study = runtime.config.study
    if latest is not None and (
        latest.status == SessionStatus.IN_PROGRESS or not study.allow_repeat
    ):
        return latest
    return None


def _cookie_session(
    db: Session, runtime: StudyRuntime, ids: EntryIds, cookie_token: str | None
) -> ParticipantSession | None:
    current = session_by_token(db, cookie_token) if cookie_token else None
    if current is None or current.participant.study_id != runtime.study_id:
        return None
    return current if ids.external_id in (None, current.participant.external_id) else None


def has_session(
    db: Session, runtime: StudyRuntime, ids: EntryIds, cookie_token: str | None
) -> bool:
    """GET /'s read-only first look: does this arrival resume a stored session? Anything else
    is a new arrival, answered with an entry token and no row (docs/api.md "Identity")."""
    if _cookie_session(db, runtime, ids, cookie_token) is not None:
        return True
    return ids.external_id is not None and _latest_session(db, runtime, ids.external_id) is not None


def resume(
    db: Session, runtime: StudyRuntime, ids: EntryIds, cookie_token: str | None
) -> tuple[bool, str | None]:
    """The write of a resuming GET / (run by the writer): (resumed, new cookie token or None to
    keep the cookie). (False, None) if there is nothing to resume after all."""
    current = _cookie_session(db, runtime, ids, cookie_token)
    if current is not None:
        touch(current)
        db.commit()
        return True, None
    latest = _latest_session(db, runtime, ids.external_id) if ids.external_id else None
    if latest is None:
        return False, None
    if not runtime.config.study.resume_by_participant_id:
        raise Forbidden("this participant id already has a session in another browser")
    token = new_token()
    latest.token_hash = hash_token(token)
    touch(latest)
    db.commit()
    log.info("session %s resumed by participant id (new token)", latest.public_id)
    return True, token


def consent_entry(
    db: Session,
    runtime: StudyRuntime,
    ticket: EntryTicket,
    token: str,
    user_agent: str | None,
    refuse_new: str | None = None,
) -> dict[str, str]:
    """POST /api/consent with an entry token (run by the writer): the participant, the session
    (consented), its assignment and every trial, created together. `token` is derived from the
    ticket, so a retried or double-clicked consent finds the session it made and creates no
    second one; an id that got a session meanwhile (another browser) resumes it. refuse_new: the
    409 for a new session (the study is paused or closed); an existing one still resumes."""
    for attempt in range(2):
        sess = session_by_token(db, token)
        if sess is None:
            sess = _latest_session(db, runtime, ticket.external_id)
            if sess is not None:
                if not runtime.config.study.resume_by_participant_id:
                    raise Forbidden("this participant id already has a session in another browser")
                sess.token_hash = hash_token(token)
        if sess is not None:
            if sess.participant.study_id != runtime.study_id:
                raise Forbidden("this entry belongs to another study")
            check_writable(sess)
            if sess.consented_at is None:
                sess.consented_at = utcnow()
            touch(sess)
            db.commit()
            return {"consented_at": iso(sess.consented_at)}
        if refuse_new is not None:
            raise Conflict(refuse_new)
        try:
            sess = _create_session(db, runtime, ticket, token, user_agent)
            db.commit()
            assert sess.consented_at is not None
            return {"consented_at": iso(sess.consented_at)}
        except IntegrityError:
            # The same id or token was created at once by another process: use that one.
            db.rollback()
            if attempt:
                raise
    raise AssertionError("unreachable")


def _arm_counts(db: Session, runtime: StudyRuntime) -> tuple[list[int], list[list[int]]]:
    """Sessions that count for balance (study.order_balance): per arm, and per arm and Latin row
    (the row is only drawn under maze_order = "latin"; NULL rows count for the arm only)."""
    study = runtime.config.study
    q = (
        select(Assignment.order_index, Assignment.latin_row, func.count())
        .join(ParticipantSession, ParticipantSession.id == Assignment.session_id)
        .join(Participant, Participant.id == ParticipantSession.participant_id)
        .where(Participant.study_id == runtime.study_id, ParticipantSession.pilot == false())
    )
    # Sessions exist only once consented (consent_entry), so an entry never holds a slot.
    if study.order_balance == "completed":
        q = q.where(ParticipantSession.status == SessionStatus.COMPLETED)
    elif study.order_balance == "completed_or_active":
        cutoff = utcnow() - timedelta(minutes=study.abandon_after_minutes)
        q = q.where(
            (ParticipantSession.status == SessionStatus.COMPLETED)
            | (
                (ParticipantSession.status == SessionStatus.IN_PROGRESS)
                & (ParticipantSession.last_seen_at >= cutoff)
            )
        )
    n_arms = len(runtime.policy_orders)
    n_rows = latin_rows(runtime.test_mazes, study.fixed_positions)
    counts = [0] * n_arms
    rows = [[0] * n_rows for _ in range(n_arms)]
    grouped = q.group_by(Assignment.order_index, Assignment.latin_row)
    for index, row, n in db.execute(grouped):
        if 0 <= index < n_arms:
            counts[index] += n
            if row is not None and 0 <= row < n_rows:
                rows[index][row] += n
    return counts, rows


def _create_session(
    db: Session, runtime: StudyRuntime, ticket: EntryTicket, token: str, user_agent: str | None
) -> ParticipantSession:
    """Participant (if new) + consented session + assignment + every trajectory, flushed
    together."""
    study = runtime.config.study
    if db.get_bind().dialect.name == "postgresql":
        # Serialise assignments per study so that two concurrent entries see each other's order.
        db.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": 7_100_000 + runtime.study_id})
    participant = db.scalars(
        select(Participant).where(
            Participant.study_id == runtime.study_id,
            Participant.external_id == ticket.external_id,
        )
    ).one_or_none()
    if participant is None:
        participant = Participant(
            study_id=runtime.study_id,
            external_id=ticket.external_id,
            prolific_pid=ticket.prolific_pid,
            prolific_study_id=ticket.prolific_study_id,
        )
        db.add(participant)
        db.flush()
    seed = secrets.randbits(63)
    practice = None
    if runtime.practice_maze is not None and runtime.practice_policy is not None:
        practice = (
            runtime.practice_maze,
            runtime.practice_policy,
            study.practice.max_moves,
            study.practice.robot_color,
        )
    arm_counts, latin_counts = _arm_counts(db, runtime)
    p = plan(
        seed=seed,
        order_counts=arm_counts,
        policy_orders=runtime.policy_orders,
        test_mazes=runtime.test_mazes,
        fixed_positions=study.fixed_positions,
        robot_colors=study.robot_colors,
        shuffle_colors=study.shuffle_colors,
        bias_orders=runtime.condition_orders,
        bias_sampling=study.bias_sampling,
        solutions=runtime.solutions,
        max_moves=max_test_moves(runtime.config, runtime.kind),
        practice=practice,
        arm_groups=runtime.arm_groups,
        maze_order_mode=study.maze_order,
        latin_counts=latin_counts,
        one_robot=study.design == "between",
    )
    now = utcnow()
    sess = ParticipantSession(
        public_id=str(uuid.uuid4()),
        participant_id=participant.id,
        token_hash=hash_token(token),
        status=SessionStatus.IN_PROGRESS,
        prolific_session_id=ticket.prolific_session_id,
        user_agent=(user_agent or "")[:500] or None,
        started_at=now,
        last_seen_at=now,
        consented_at=now,
        pilot=ticket.pilot,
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
            latin_row=p.latin_row,
        )
    )
    db.add_all(
        Trial(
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
            states=t.states,
        )
        for t in p.trials
    )
    db.flush()
    log.info(
        "new session %s for %s: order %d %s%s",
        sess.public_id,
        ticket.external_id,
        p.order_index,
        p.policy_order,
        " (pilot)" if ticket.pilot else "",
    )
    return sess

"""Entry (GET /): resolve the link's ids and the cookie to a session, creating the participant,
the session, its assignment and every trial in one transaction (docs/api.md "Identity")."""

from __future__ import annotations

import logging
import secrets
import uuid
from dataclasses import dataclass
from datetime import timedelta

from sqlalchemy import func, select, text
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.clock import utcnow
from server.db.models import (
    Assignment,
    Participant,
    ParticipantSession,
    SessionStatus,
    Trial,
)
from server.errors import FieldError, Forbidden
from server.participant.sessions import session_by_token, touch
from server.study.assignment import plan
from server.study.design import latin_rows
from server.study.runtime import StudyRuntime
from server.tokens import hash_token, new_token

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EntryIds:
    external_id: str | None
    prolific_pid: str | None
    prolific_study_id: str | None
    prolific_session_id: str | None
    user_agent: str | None


def enter(
    db: Session, runtime: StudyRuntime, ids: EntryIds, cookie_token: str | None
) -> tuple[ParticipantSession, str | None]:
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
                select(ParticipantSession)
                .where(ParticipantSession.participant_id == participant.id)
                .order_by(ParticipantSession.id.desc())
                .limit(1)
            ).one_or_none()
            if latest is not None and (
                latest.status == SessionStatus.IN_PROGRESS or not study.allow_repeat
            ):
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


def _arm_counts(db: Session, runtime: StudyRuntime) -> tuple[list[int], list[list[int]]]:
    """Sessions that count for balance (study.order_balance): per arm, and per arm and Latin row
    (the row is only drawn under maze_order = "latin"; NULL rows count for the arm only)."""
    study = runtime.config.study
    q = (
        select(Assignment.order_index, Assignment.latin_row, func.count())
        .join(ParticipantSession, ParticipantSession.id == Assignment.session_id)
        .join(Participant, Participant.id == ParticipantSession.participant_id)
        .where(Participant.study_id == runtime.study_id)
    )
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
    db: Session,
    runtime: StudyRuntime,
    participant: Participant | None,
    external_id: str,
    ids: EntryIds,
) -> tuple[ParticipantSession, str]:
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
        # A firefighter grid has no terminal: its trajectory lasts the configured moves.
        max_moves=study.firefighter_moves if runtime.kind == "firefighter" else study.max_moves,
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
        "new session %s for %s: order %d %s",
        sess.public_id,
        external_id,
        p.order_index,
        p.policy_order,
    )
    return sess, token

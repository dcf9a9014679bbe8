"""A participant's session from its cookie (looked up by the token's SHA-256); marking it seen."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session, joinedload

from server.clock import utcnow
from server.db.models import ParticipantSession
from server.errors import Unauthorized
from server.study.runtime import StudyRuntime
from server.tokens import hash_token


def session_by_token(db: Session, token: str) -> ParticipantSession | None:
    return db.scalars(
        select(ParticipantSession)
        .options(
            joinedload(ParticipantSession.participant), joinedload(ParticipantSession.assignment)
        )
        .where(ParticipantSession.token_hash == hash_token(token))
    ).one_or_none()


def participant_session(
    db: Session, runtime: StudyRuntime, token: str | None
) -> ParticipantSession:
    """The session of a pl_session cookie (looked up by its SHA-256) in this study, else 401."""
    sess = session_by_token(db, token) if token else None
    if sess is None or sess.participant.study_id != runtime.study_id:
        raise Unauthorized.no_session()
    return sess


def touch(sess: ParticipantSession) -> None:
    sess.last_seen_at = utcnow()

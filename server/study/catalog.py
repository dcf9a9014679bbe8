"""The study registry (table study_registry): every study of the server by slug, its status and
config text; the status rules (draft -> open <-> paused -> closed), the freeze rule (a consented
session freezes the content) and the participant cap. Every SQL statement about it is here."""

from __future__ import annotations

import time
from datetime import timedelta
from typing import Any

from sqlalchemy import Select, func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.clock import utcnow
from server.db.models import (
    AuditRecord,
    Participant,
    ParticipantSession,
    SessionStatus,
    Study,
    StudyEntry,
    StudyStatus,
)
from server.errors import Conflict
from server.study.config import LoadedConfig

# What each status may become; anything else is a 409.
TRANSITIONS: dict[str, frozenset[str]] = {
    StudyStatus.DRAFT: frozenset({StudyStatus.OPEN}),
    StudyStatus.OPEN: frozenset({StudyStatus.PAUSED, StudyStatus.CLOSED}),
    StudyStatus.PAUSED: frozenset({StudyStatus.OPEN, StudyStatus.CLOSED}),
    StudyStatus.CLOSED: frozenset(),
}
SOURCE_FILE, SOURCE_ADMIN = "file", "admin"
# The actor of the audit record when the server itself closes a study (its cap reached).
SERVER_ACTOR = "server"


class FileStudyConflict(Exception):
    """A file of APP_STUDY_CONFIG names the slug of a study made in the admin: rename one."""


def get_entry(db: Session, slug: str) -> StudyEntry | None:
    return db.scalars(select(StudyEntry).where(StudyEntry.slug == slug)).one_or_none()


def entries(db: Session) -> list[StudyEntry]:
    return list(db.scalars(select(StudyEntry).order_by(StudyEntry.created_at, StudyEntry.id)))


def status_of(db: Session, slug: str) -> str | None:
    return db.scalars(select(StudyEntry.status).where(StudyEntry.slug == slug)).one_or_none()


def register_file_study(db: Session, loaded: LoadedConfig) -> StudyEntry:
    """The registry row of a file study (startup): created `open`; an existing row keeps the
    status an admin set and takes the file's text when it changed (record_study has refused a
    change under data already). Idempotent across restarts and workers."""
    for attempt in range(2):
        entry = get_entry(db, loaded.config_id)
        if entry is not None:
            if entry.source != SOURCE_FILE:
                raise FileStudyConflict(
                    f"{loaded.path}: study.id {loaded.config_id!r} is a study made in the admin; "
                    "give the file another study.id"
                )
            if entry.content_hash != loaded.content_hash:
                entry.config_text, entry.content_hash = loaded.text, loaded.content_hash
                entry.version += 1
                entry.updated_at = utcnow()
                db.commit()
            return entry
        db.add(_new_entry(loaded, StudyStatus.OPEN, SOURCE_FILE, f"file:{loaded.path.name}"))
        try:
            db.commit()
        except IntegrityError:  # another worker registered it first: read its row
            db.rollback()
            if attempt:
                raise
    raise AssertionError("unreachable")


def add_draft(db: Session, loaded: LoadedConfig, actor: str) -> StudyEntry:
    """A new draft with this text (flushed, not committed); 409 when the slug exists."""
    if get_entry(db, loaded.config_id) is not None or _has_study_rows(db, loaded.config_id):
        raise Conflict(f"a study with id {loaded.config_id!r} exists: give study.id a new version")
    entry = _new_entry(loaded, StudyStatus.DRAFT, SOURCE_ADMIN, actor)
    db.add(entry)
    try:
        db.flush()
    except IntegrityError as e:  # created at the same moment by another request
        db.rollback()
        raise Conflict(f"a study with id {loaded.config_id!r} exists") from e
    return entry


def replace_text(db: Session, entry: StudyEntry, loaded: LoadedConfig) -> None:
    """A draft's new text (flushed); 409 unless it is a draft without a consented session."""
    check_editable(db, entry)
    # A browser's textarea turns CRLF into LF: the same lines with other line ends are the same
    # text, and the stored one (its bytes, its hash) is kept.
    if _lines(loaded.text) != _lines(entry.config_text):
        entry.config_text, entry.content_hash = loaded.text, loaded.content_hash
        entry.version += 1
    entry.updated_at = utcnow()
    db.flush()


def _lines(text: str) -> str:
    return text.replace("\r\n", "\n")


def check_editable(db: Session, entry: StudyEntry) -> None:
    if content_frozen(db, entry):
        raise Conflict(
            f"study {entry.slug!r} has a consented participant: its content is frozen "
            "(duplicate it as a draft under a new study.id)"
        )
    if entry.status != StudyStatus.DRAFT:
        raise Conflict(f"study {entry.slug!r} is {entry.status}, not a draft: it cannot be edited")


def set_status(entry: StudyEntry, new: str) -> str:
    """draft -> open <-> paused -> closed; the old status (409 for any other change)."""
    old = entry.status
    if new not in TRANSITIONS.get(old, frozenset()):
        raise Conflict(f"study {entry.slug!r} is {old}: it cannot become {new}")
    entry.status = new
    entry.updated_at = utcnow()
    return old


def delete_draft(db: Session, entry: StudyEntry) -> None:
    """Deletes a draft that has no participant at all (flushed); 409 otherwise."""
    if entry.status != StudyStatus.DRAFT:
        raise Conflict(f"study {entry.slug!r} is {entry.status}: only a draft can be deleted")
    if _has_study_rows(db, entry.slug):
        raise Conflict(f"study {entry.slug!r} has participants: it cannot be deleted")
    db.delete(entry)
    db.flush()


def _new_entry(loaded: LoadedConfig, status: str, source: str, actor: str) -> StudyEntry:
    now = utcnow()
    return StudyEntry(
        slug=loaded.config_id,
        status=status,
        source=source,
        config_text=loaded.text,
        content_hash=loaded.content_hash,
        version=1,
        created_at=now,
        updated_at=now,
        created_by=actor[:100],
    )


# ---- participants of a slug (every `studies` row of that config id) ---------------------------


def _sessions_of(slug: str) -> Select[Any]:
    return (
        select(func.count())
        .select_from(ParticipantSession)
        .join(Participant, Participant.id == ParticipantSession.participant_id)
        .join(Study, Study.id == Participant.study_id)
        .where(Study.config_id == slug)
    )


def _has_study_rows(db: Session, slug: str) -> bool:
    """Whether any participant (consented or not, pilot or not) was ever stored under slug."""
    q = (
        select(func.count())
        .select_from(Participant)
        .join(Study, Study.id == Participant.study_id)
        .where(Study.config_id == slug)
    )
    return bool(db.scalar(q))


def is_frozen(db: Session, slug: str, pilots_freeze: bool = True) -> bool:
    """A consented session (pilot ones too unless pilots_freeze is false)."""
    q = _sessions_of(slug).where(ParticipantSession.consented_at.is_not(None))
    if not pilots_freeze:
        q = q.where(ParticipantSession.pilot.is_(False))
    return bool(db.scalar(q))


def content_frozen(db: Session, entry: StudyEntry) -> bool:
    """The freeze rule: a consented session freezes a study's text, except a draft's pilot
    sessions ("preview as participant"): a draft stays editable, and its pilots' data stays
    under the content they saw (its own `studies` row, by content hash)."""
    return is_frozen(db, entry.slug, pilots_freeze=entry.status != StudyStatus.DRAFT)


def completed_count(db: Session, slug: str) -> int:
    """Completed non-pilot sessions: what study.max_participants counts."""
    q = _sessions_of(slug).where(
        ParticipantSession.status == SessionStatus.COMPLETED,
        ParticipantSession.pilot.is_(False),
    )
    return int(db.scalar(q) or 0)


def participant_counts(db: Session) -> dict[str, dict[str, int]]:
    """Per slug: non-pilot sessions by stored status (in_progress, completed, withdrawn) and the
    pilot sessions, all four keys always present."""
    q = (
        select(Study.config_id, ParticipantSession.status, ParticipantSession.pilot, func.count())
        .select_from(ParticipantSession)
        .join(Participant, Participant.id == ParticipantSession.participant_id)
        .join(Study, Study.id == Participant.study_id)
        .group_by(Study.config_id, ParticipantSession.status, ParticipantSession.pilot)
    )
    out: dict[str, dict[str, int]] = {}
    for slug, status, pilot, n in db.execute(q):
        counts = out.setdefault(slug, empty_counts())
        key = "pilot" if pilot else status
        counts[key] = counts.get(key, 0) + int(n)
    return out


def abandoned_count(db: Session, slug: str, minutes: int) -> int:
    """Non-pilot sessions in progress but not seen for `minutes`: the dashboard's derived
    "abandoned" (never stored; they stay among the stored in_progress)."""
    cutoff = utcnow() - timedelta(minutes=minutes)
    q = _sessions_of(slug).where(
        ParticipantSession.status == SessionStatus.IN_PROGRESS,
        ParticipantSession.pilot.is_(False),
        ParticipantSession.last_seen_at < cutoff,
    )
    return int(db.scalar(q) or 0)


def empty_counts() -> dict[str, int]:
    return {
        SessionStatus.IN_PROGRESS.value: 0,
        SessionStatus.COMPLETED.value: 0,
        SessionStatus.WITHDRAWN.value: 0,
        "pilot": 0,
    }


def close_if_full(db: Session, slug: str, cap: int | None) -> bool:
    """Closes an open or paused study whose completed non-pilot sessions reached `cap`
    (committed, audited as the server); whether it closed it now."""
    if cap is None:
        return False
    entry = get_entry(db, slug)
    if entry is None or entry.status not in (StudyStatus.OPEN, StudyStatus.PAUSED):
        return False
    done = completed_count(db, slug)
    if done < cap:
        return False
    old = set_status(entry, StudyStatus.CLOSED)
    db.add(
        AuditRecord(
            actor=SERVER_ACTOR,
            action="study_close",
            target=slug,
            detail=f"{old} -> closed: {done} completed of study.max_participants = {cap}",
        )
    )
    db.commit()
    return True


class StatusCache:
    """The registry status of a slug as read at most ttl_s ago: the participant entry checks it
    on every visit without a database read each time (every worker rereads it within ttl_s)."""

    def __init__(self, ttl_s: float = 1.0) -> None:
        self.ttl_s = ttl_s
        self._seen: dict[str, tuple[float, str | None]] = {}

    def fresh(self, slug: str) -> tuple[str | None] | None:
        """(status,) when read within ttl_s, else None."""
        hit = self._seen.get(slug)
        if hit is None or time.monotonic() - hit[0] > self.ttl_s:
            return None
        return (hit[1],)

    def put(self, slug: str, status: str | None) -> None:
        self._seen[slug] = (time.monotonic(), status)

    def forget(self, slug: str) -> None:
        """After a change in this process: the next read goes to the database."""
        self._seen.pop(slug, None)

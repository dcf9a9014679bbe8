"""The studies table: one row per study config as it was when data was collected (config id +
SHA-256 of its text), recorded at startup; a changed file under an id that has data is refused."""

from __future__ import annotations

from importlib import metadata

from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.db.models import Participant, ParticipantSession, Study


class StudyVersionConflict(Exception):
    """The config id already has participants under different content: bump its version."""


def solver_version() -> str:
    """The installed project's version: stored with each study and in every export bundle."""
    try:
        return metadata.version("predictability-lab")
    except metadata.PackageNotFoundError:
        return "unknown"


def record_study(
    db: Session,
    *,
    config_id: str,
    content_hash: str,
    config_text: str,
    solver_version: str,
    pilots_only_ok: bool = False,
) -> int:
    """The studies row of this config; refuses a changed file under an id that already has data
    (pilots_only_ok: data of pilot sessions alone does not count, a draft's previews)."""
    same = db.scalars(select(Study).where(Study.config_id == config_id)).all()
    for study in same:
        if study.content_hash == content_hash:
            return study.id
    for study in same:
        counted = (
            select(func.count()).select_from(Participant).where(Participant.study_id == study.id)
        )
        if pilots_only_ok:
            counted = counted.where(Participant.sessions.any(ParticipantSession.pilot.is_(False)))
        n = db.scalar(counted)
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

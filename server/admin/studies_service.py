"""The studies API's logic: a study's text validated by the loader the files use, drafts made and
replaced, status changes, deletion (each audited), the list, one study, and its preview."""

from __future__ import annotations

import tomllib
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.orm import Session
from sqlalchemy.orm import sessionmaker as SessionMaker

from server.admin import store
from server.clock import iso
from server.db.models import SessionStatus, StudyEntry, StudyStatus
from server.errors import FieldError, NotFound
from server.study import catalog
from server.study.config import ConfigError, LoadedConfig, StudySection, load_config_text
from server.study.duplicate import next_slug, with_study_id
from server.study.jobs import check_size
from server.study.preview import preview

# What stands for the file in the errors of a text sent to the API ("config_toml: [mazes.M1] ...").
CONFIG_NAME = "config_toml"
# A 200 x 200 maze is about 40 kB of layout.
MAX_CONFIG_CHARS = 2_000_000  # within the 4 MiB body limit of these routes (middleware.py)


class DuplicateIn(BaseModel):
    """The new draft's study.id; without one, the next version of the original's."""

    model_config = ConfigDict(extra="forbid")
    slug: Annotated[str | None, Field(min_length=1, max_length=100)] = None


class StudyIn(BaseModel):
    """A study's config text, in the format of study_configs/*.toml."""

    model_config = ConfigDict(extra="forbid")
    config_toml: Annotated[str, Field(min_length=1, max_length=MAX_CONFIG_CHARS)]


def config_error_body(error: ConfigError) -> dict[str, Any]:
    """The 422 body: the loader's message (`file: [table] key: message`) and its parts."""
    return {
        "message": str(error),
        "errors": [{"file": error.path, "key": error.key, "message": error.message}],
    }


def _entry(db: Session, slug: str) -> StudyEntry:
    entry = catalog.get_entry(db, slug[:100])
    if entry is None:
        raise NotFound(f"no study with id {slug[:100]!r}")
    return entry


def _loaded(entry: StudyEntry) -> LoadedConfig:
    """A stored study's text, loaded as the files are (it was valid when it was stored)."""
    return load_config_text(entry.config_text, f"{entry.slug}.toml")


def _short(entry: StudyEntry) -> dict[str, Any]:
    return {"slug": entry.slug, "status": entry.status, "version": entry.version}


def summary(entry: StudyEntry, counts: dict[str, int]) -> dict[str, Any]:
    return {
        **_short(entry),
        "source": entry.source,
        "content_hash": entry.content_hash,
        "created_at": iso(entry.created_at),
        "updated_at": iso(entry.updated_at),
        "created_by": entry.created_by,
        "participants": counts,
    }


def _counts(db: Session, entry: StudyEntry, stored: dict[str, dict[str, int]]) -> dict[str, int]:
    """The study's sessions by stored status, plus `abandoned`: of the in_progress ones, those
    not seen for its study.abandon_after_minutes (as the dashboard derives it)."""
    counts = dict(stored.get(entry.slug, catalog.empty_counts()))
    counts["abandoned"] = (
        catalog.abandoned_count(db, entry.slug, abandon_minutes(entry.config_text))
        if counts[SessionStatus.IN_PROGRESS.value]
        else 0
    )
    return counts


def abandon_minutes(config_text: str) -> int:
    """study.abandon_after_minutes of a stored (so valid) text, read without solving it."""
    minutes = tomllib.loads(config_text).get("study", {}).get("abandon_after_minutes")
    default: int = StudySection.model_fields["abandon_after_minutes"].default
    return int(minutes) if minutes is not None else default


def list_studies(db: Session) -> dict[str, Any]:
    """Every study, oldest first, with its participants (sessions) by status."""
    stored = catalog.participant_counts(db)
    return {"studies": [summary(e, _counts(db, e, stored)) for e in catalog.entries(db)]}


def study_detail(db: Session, slug: str) -> dict[str, Any]:
    """One study: its summary, whether it is frozen, its cap, and its config text."""
    entry = _entry(db, slug)
    counts = _counts(db, entry, catalog.participant_counts(db))
    cap = _loaded(entry).config.study.max_participants
    return {
        **summary(entry, counts),
        "frozen": catalog.content_frozen(db, entry),
        "max_participants": cap,
        "completed": catalog.completed_count(db, entry.slug),
        "config_toml": entry.config_text,
    }


def create_study(db: Session, actor: str, body: StudyIn) -> dict[str, Any]:
    """A new draft from valid text (ConfigError for invalid text, 409 for a known slug)."""
    loaded = load_config_text(body.config_toml, CONFIG_NAME)
    entry = catalog.add_draft(db, loaded, actor)
    store.add_audit(
        db, actor, "study_create", entry.slug, f"draft, sha256 {entry.content_hash[:12]}"
    )
    db.commit()
    return _short(entry)


def replace_study(db: Session, actor: str, slug: str, body: StudyIn) -> dict[str, Any]:
    """A draft's text replaced by valid text with the same study.id; nothing changes otherwise."""
    entry = _entry(db, slug)
    catalog.check_editable(db, entry)
    loaded = load_config_text(body.config_toml, CONFIG_NAME)
    if loaded.config_id != entry.slug:
        raise FieldError(
            "config_toml",
            f"study.id is {loaded.config_id!r}, this draft is {entry.slug!r}: a new id is a new "
            "study (POST /api/admin/studies)",
        )
    before = entry.version
    catalog.replace_text(db, entry, loaded)
    if entry.version != before:
        store.add_audit(
            db, actor, "study_edit", entry.slug,
            f"version {entry.version}, sha256 {entry.content_hash[:12]}",
        )  # fmt: skip
    db.commit()
    return _short(entry)


def duplicate_study(db: Session, actor: str, slug: str, body: DuplicateIn) -> dict[str, Any]:
    """A new draft with the study's text under a new study.id (any status may be duplicated:
    a frozen study's change is a new study). 409 for a known new id; 422 if the text's id line
    cannot be found or the new id is invalid (the loader's error)."""
    entry = _entry(db, slug)
    taken = {e.slug for e in catalog.entries(db)} | {st.config_id for st in store.study_rows(db)}
    new_slug = body.slug or next_slug(entry.slug, taken)
    try:
        text = with_study_id(entry.config_text, new_slug)
    except ValueError as e:
        raise FieldError("slug", f"{entry.slug}: {e}") from e
    loaded = load_config_text(text, CONFIG_NAME)
    new = catalog.add_draft(db, loaded, actor)
    store.add_audit(db, actor, "study_create", new.slug, f"draft, duplicate of {entry.slug}")
    db.commit()
    return _short(new)


def config_download(db: Session, slug: str) -> tuple[str, str]:
    """(file name, text) of a study's config."""
    entry = _entry(db, slug)
    return f"{entry.slug}.toml", entry.config_text


ACTIONS = {"open": StudyStatus.OPEN, "pause": StudyStatus.PAUSED, "close": StudyStatus.CLOSED}


def change_status(
    db: Session, actor: str, slug: str, action: str, statuses: catalog.StatusCache
) -> dict[str, str]:
    """open / pause / close (draft -> open <-> paused -> closed; 409 otherwise), audited."""
    entry = _entry(db, slug)
    new = ACTIONS[action]
    old = catalog.set_status(entry, new)
    store.add_audit(db, actor, f"study_{action}", entry.slug, f"{old} -> {new}")
    db.commit()
    statuses.forget(entry.slug)
    return {"status": entry.status}


def delete_study(db: Session, actor: str, slug: str) -> dict[str, Any]:
    """Deletes a draft without participants (409 otherwise), audited."""
    entry = _entry(db, slug)
    slug, version = entry.slug, entry.version
    catalog.delete_draft(db, entry)
    store.add_audit(db, actor, "study_delete", slug, f"draft version {version}")
    db.commit()
    return {"slug": slug, "deleted": True}


def study_preview(sessionmaker: SessionMaker[Session], slug: str, max_cells: int) -> dict[str, Any]:
    """The solver's view of every maze x condition of the study (solved here, off the event
    loop: the route is sync, so it runs in the threadpool). The solve jobs' size limit holds
    here too: 422 (SolveTooLarge) beyond APP_SOLVE_MAX_CELLS."""
    with sessionmaker() as db:
        loaded = _loaded(_entry(db, slug))
    check_size(loaded, max_cells)
    return preview(loaded)

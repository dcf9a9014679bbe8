"""The studies a process serves besides the default one: each slug's runtime (its policies solved,
its `studies` row), built from the registry's text on the first request that needs it and rebuilt
when a draft's text changed. The default study's runtime is startup's (server/app.py)."""

from __future__ import annotations

import asyncio
import logging
import time
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session
from sqlalchemy.orm import sessionmaker as SessionMaker
from starlette.concurrency import run_in_threadpool

from server.db.models import StudyEntry, StudyStatus
from server.study.config import LoadedConfig, load_config_text
from server.study.registry import record_study, solver_version
from server.study.runtime import StudyRuntime, build_runtime, solve_all

log = logging.getLogger(__name__)

# How old a slug's registry read may be: a draft's new text is served within this time.
CHECK_EVERY_S = 1.0


class UnknownStudy(LookupError):
    """No study of the registry has this slug."""


@dataclass
class _Served:
    runtime: StudyRuntime  # its content_hash is the registry text's it was built from
    checked_at: float


def solved_runtime(db: Session, loaded: LoadedConfig, *, draft: bool = False) -> StudyRuntime:
    """A study's runtime: every policy solved (a ConfigError if a condition is ill-defined on
    one of its mazes), its `studies` row recorded. draft: a text that may change after its
    previews (pilot-only data does not pin it, docs/studies.md "The freeze rule")."""
    solutions = solve_all(loaded)
    study_id = record_study(
        db,
        config_id=loaded.config_id,
        content_hash=loaded.content_hash,
        config_text=loaded.text,
        solver_version=solver_version(),
        pilots_only_ok=draft,
    )
    return build_runtime(loaded, solutions, study_id)


class ServedStudies:
    """slug -> runtime for /s/{slug}/… and /api/admin/studies/{slug}/…. Only the registry's
    content hash is read per request (at most once a second per slug); a slug is solved once
    per text, one build at a time per slug, in the threadpool."""

    def __init__(self, sessionmaker: SessionMaker[Session]) -> None:
        self._sessionmaker = sessionmaker
        self._served: dict[str, _Served] = {}
        self._locks: dict[str, asyncio.Lock] = {}
        self.default: StudyRuntime | None = None

    def put(self, runtime: StudyRuntime) -> None:
        """A runtime solved at startup (another file of APP_STUDY_CONFIG's folder)."""
        self._served[runtime.config_id] = _Served(runtime, time.monotonic())

    async def runtime(self, slug: str) -> StudyRuntime:
        """The runtime of `slug`; UnknownStudy when the registry has no such study."""
        if self.default is not None and slug == self.default.config_id:
            return self.default
        hit = self._served.get(slug)
        if hit is not None and time.monotonic() - hit.checked_at < CHECK_EVERY_S:
            return hit.runtime
        lock = self._locks.setdefault(slug, asyncio.Lock())
        async with lock:
            return await run_in_threadpool(self.refresh, slug)

    def refresh(self, slug: str) -> StudyRuntime:
        """The slug's runtime, rebuilt if its registry text changed (blocking: a solve)."""
        with self._sessionmaker() as db:
            # The recheck reads the hash and status only; the text (up to 2 MB) when it changed.
            row = db.execute(
                select(StudyEntry.content_hash, StudyEntry.status).where(StudyEntry.slug == slug)
            ).one_or_none()
            if row is None:
                self._served.pop(slug, None)
                raise UnknownStudy(slug)
            content_hash, status = row
            hit = self._served.get(slug)
            if hit is not None and hit.runtime.content_hash == content_hash:
                hit.checked_at = time.monotonic()
                return hit.runtime
            t0 = time.perf_counter()
            text = db.scalar(select(StudyEntry.config_text).where(StudyEntry.slug == slug))
            loaded = load_config_text(text or "", f"{slug}.toml")
            runtime = solved_runtime(db, loaded, draft=status == StudyStatus.DRAFT)
        log.info("study %s served (solved in %.2f s)", slug, time.perf_counter() - t0)
        self._served[slug] = _Served(runtime, time.monotonic())
        return runtime

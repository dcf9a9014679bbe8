"""Whether the study served at / takes new participants: its registry status (paused or closed:
no), read from the database at most about once a second per process (StatusCache)."""

from __future__ import annotations

from starlette.concurrency import run_in_threadpool

from server.db.models import StudyStatus
from server.deps import Services
from server.study import catalog

# What a participant who arrives at a study that is not open reads (docs/studies.md).
REFUSALS: dict[str, str] = {
    StudyStatus.PAUSED: "This study is not taking participants right now. Please try again later.",
    StudyStatus.CLOSED: (
        "This study is closed: it is not taking participants any more. Thank you for your interest."
    ),
}


async def refusal(services: Services) -> str | None:
    """The polite refusal for a new participant of the default study, or None when it is open.
    A participant with a session is never asked: they finish normally."""
    slug = services.runtime.config_id
    hit = services.study_statuses.fresh(slug)
    if hit is not None:
        status = hit[0]
    else:

        def read() -> str | None:
            with services.read_sessionmaker() as db:
                return catalog.status_of(db, slug)

        status = await run_in_threadpool(read)
        services.study_statuses.put(slug, status)
    return REFUSALS.get(status) if status is not None else None

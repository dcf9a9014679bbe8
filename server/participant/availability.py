"""Whether a study takes new participants: its registry status (draft, paused or closed: no; a
pilot link passes), read from the database at most about once a second per process
(StatusCache)."""

from __future__ import annotations

from starlette.concurrency import run_in_threadpool

from server.db.models import StudyStatus
from server.deps import Services
from server.study import catalog

# What a participant who arrives at a study that is not open reads (docs/studies.md).
REFUSALS: dict[str, str] = {
    # A draft is reached only by its pilot links ("preview as participant").
    StudyStatus.DRAFT: "This study is not taking participants right now. Please try again later.",
    StudyStatus.PAUSED: "This study is not taking participants right now. Please try again later.",
    StudyStatus.CLOSED: (
        "This study is closed: it is not taking participants any more. Thank you for your interest."
    ),
}


async def refusal(services: Services, slug: str) -> str | None:
    """The polite refusal for a new participant of study `slug`, or None when it is open. A
    participant with a session is never asked: they finish normally."""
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

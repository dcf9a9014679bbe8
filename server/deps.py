"""The typed application state (Services) and the dependency aliases handlers declare.

create_app builds one Services and keeps it as app.state.services; the lifespan sets `runtime`
once, after startup has solved the study, and nothing writes it again. Handlers never read
app.state themselves: they declare one of the aliases below.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Annotated

from fastapi import Depends, HTTPException, Request
from fastapi.templating import Jinja2Templates
from sqlalchemy import Engine
from sqlalchemy.orm import Session
from sqlalchemy.orm import sessionmaker as SessionMaker

from server.admin.cache import AnalysisCache
from server.admin.throttle import Throttle
from server.db.writer import Writer
from server.participant.cache import HotPathCache
from server.participant.entry_limit import EntryLimiter
from server.participant.links import Links
from server.settings import Settings
from server.study.catalog import StatusCache
from server.study.config import ConfigError
from server.study.runtime import StudyRuntime
from server.study.served import ServedStudies, UnknownStudy


@dataclass(eq=False)
class Services:
    """Everything a request may use, built once per app."""

    settings: Settings
    engine: Engine
    sessionmaker: SessionMaker[Session]  # write sessions (SQLite: BEGIN IMMEDIATE)
    read_sessionmaker: SessionMaker[Session]  # read sessions: no write lock at BEGIN
    writer: Writer  # every participant write: group commit (server/db/writer.py)
    hot_cache: HotPathCache
    templates: Jinja2Templates
    asset_version: str
    login_throttle: Throttle  # failed admin logins per address (server/admin/throttle.py)
    token_throttle: Throttle  # failed bearer tokens per address
    links: Links  # the entry and pilot tokens (server/participant/links.py)
    entry_limiter: EntryLimiter
    analysis_cache: AnalysisCache = field(default_factory=AnalysisCache)
    study_statuses: StatusCache = field(default_factory=StatusCache)  # registry status, ~1 s old
    served: ServedStudies | None = None  # the other studies' runtimes (/s/{slug}/…)
    _runtime: StudyRuntime | None = field(default=None, repr=False)

    @property
    def runtime(self) -> StudyRuntime:
        """The frozen study runtime: only once the lifespan's startup has run."""
        if self._runtime is None:
            raise RuntimeError("the study runtime is set by the app's lifespan (startup)")
        return self._runtime

    def started(self, runtime: StudyRuntime) -> None:
        """Called by the lifespan, after startup solved the study: the only write of runtime."""
        self._runtime = runtime
        if self.served is not None:
            self.served.default = runtime

    def served_check(self, slug: str) -> None:
        """Solves slug's text now, in this thread (a ConfigError if it cannot be served); an
        unknown slug is left to the caller's 404."""
        if self.served is None or slug == self.runtime.config_id:
            return
        try:
            self.served.refresh(slug)
        except UnknownStudy:
            return

    async def runtime_of(self, slug: str | None) -> StudyRuntime:
        """The runtime of a request's study: the default one without a slug, else the slug's
        (HTTP 404 for an unknown slug, 503 if its text cannot be solved)."""
        if slug is None or self.served is None:
            return self.runtime
        try:
            return await self.served.runtime(slug)
        except UnknownStudy:
            raise HTTPException(404, f"no study with id {slug[:100]!r}") from None
        except ConfigError as e:
            raise HTTPException(503, f"study {slug[:100]!r} cannot be served: {e}") from None


# The plain lookups are `async def`: FastAPI runs a sync dependency in its threadpool, a thread
# hop per request that cost the prediction route about a third of its throughput.
async def get_services(request: Request) -> Services:
    services: Services = request.app.state.services
    return services


ServicesDep = Annotated[Services, Depends(get_services)]


def get_db(services: ServicesDep) -> Iterator[Session]:
    """A write session (SQLite: BEGIN IMMEDIATE), closed (rolled back if open) after the request."""
    with services.sessionmaker() as db:
        yield db


def get_read_db(services: ServicesDep) -> Iterator[Session]:
    """A read-only session: no write lock is taken at BEGIN (exports, dashboards)."""
    with services.read_sessionmaker() as db:
        yield db


async def get_runtime(request: Request, services: ServicesDep) -> StudyRuntime:
    """The study of the request: the `slug` of its path (/s/{slug}/…, /api/admin/studies/{slug}/…)
    or, without one, the default study."""
    return await services.runtime_of(request.path_params.get("slug"))


async def get_settings(services: ServicesDep) -> Settings:
    return services.settings


DbDep = Annotated[Session, Depends(get_db)]
ReadDbDep = Annotated[Session, Depends(get_read_db)]
RuntimeDep = Annotated[StudyRuntime, Depends(get_runtime)]
SettingsDep = Annotated[Settings, Depends(get_settings)]

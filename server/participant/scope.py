"""Which study a participant request belongs to: the default study at / and /api/…, or a slug's at
/s/{slug}/ and /s/{slug}/api/… — its runtime, its URL prefix and its cookies (named per study and
scoped to its path, so one browser takes part in two studies without mixing them)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from fastapi import Depends, Request

from server.deps import ServicesDep
from server.participant.links import ENTRY_COOKIE
from server.study.runtime import StudyRuntime

SESSION_COOKIE = "pl_session"


@dataclass(frozen=True)
class Scope:
    runtime: StudyRuntime
    slug: str = ""  # "" for the default study

    @property
    def base(self) -> str:
        """The URL prefix of the study's pages and API: "" or "/s/{slug}"."""
        return f"/s/{self.slug}" if self.slug else ""

    @property
    def cookie_path(self) -> str:
        return f"{self.base}/"

    @property
    def session_cookie(self) -> str:
        # A distinct name as well as a path: a browser sends the default study's cookie (path
        # "/") to /s/{slug}/ too, and a request must never read another study's session.
        return f"{SESSION_COOKIE}_{self.slug}" if self.slug else SESSION_COOKIE

    @property
    def entry_cookie(self) -> str:
        return f"{ENTRY_COOKIE}_{self.slug}" if self.slug else ENTRY_COOKIE


async def get_scope(request: Request, services: ServicesDep) -> Scope:
    slug = request.path_params.get("slug")
    runtime = await services.runtime_of(slug)
    # /s/{default study's slug}/ serves the default study under its own cookies.
    return Scope(runtime, slug or "")


ScopeDep = Annotated[Scope, Depends(get_scope)]

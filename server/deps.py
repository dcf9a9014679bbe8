"""Dependency aliases: one SQLAlchemy session per request, the participant from its cookie."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Annotated, Any, TypeVar

from fastapi import Depends, Request
from sqlalchemy import Connection
from sqlalchemy.orm import Session

from server import store
from server.models import StudySession
from server.runtime import StudyRuntime
from server.settings import Settings
from server.writer import session_op

COOKIE_NAME = "pl_session"
T = TypeVar("T")


def get_session(request: Request) -> Iterator[Session]:
    """A write session (SQLite: BEGIN IMMEDIATE), closed (rolled back if open) after the request."""
    with request.app.state.sessionmaker() as db:
        yield db


def get_read_session(request: Request) -> Iterator[Session]:
    """A read-only session: no write lock is taken at BEGIN (exports, dashboards)."""
    with request.app.state.read_sessionmaker() as db:
        yield db


def get_runtime(request: Request) -> StudyRuntime:
    return request.app.state.runtime  # type: ignore[no-any-return]


def get_settings(request: Request) -> Settings:
    return request.app.state.settings  # type: ignore[no-any-return]


SessionDep = Annotated[Session, Depends(get_session)]
ReadSessionDep = Annotated[Session, Depends(get_read_session)]
RuntimeDep = Annotated[StudyRuntime, Depends(get_runtime)]
SettingsDep = Annotated[Settings, Depends(get_settings)]


def get_participant(request: Request, db: ReadSessionDep, runtime: RuntimeDep) -> StudySession:
    """The session of the pl_session cookie, for reads (writes look it up in their operation)."""
    return store.participant_session(db, runtime, request.cookies.get(COOKIE_NAME))


ParticipantDep = Annotated[StudySession, Depends(get_participant)]


async def submit(request: Request, op: Callable[[Connection], Any]) -> Any:
    """op run by the app's writer (group commit). A StoreError it returned is raised here, after
    the commit, so what it wrote first (a 409's submission_conflicts row) is kept; CommitFailed
    propagates (a 503)."""
    result = await request.app.state.writer.submit(op)
    if isinstance(result, store.StoreError):
        raise result
    return result


async def submit_orm(request: Request, fn: Callable[[Session], T]) -> T:
    """fn(Session) run by the app's writer, its StoreError raised after the commit (submit)."""
    result: T = await submit(request, session_op(fn, keep_on=(store.StoreError,)))
    return result

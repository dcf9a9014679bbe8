"""Which writes a session still takes: the two rules every participant write applies."""

from __future__ import annotations

from typing import Protocol

from server.db.models import SessionStatus
from server.errors import Conflict, Forbidden


class SessionLike(Protocol):
    """A ParticipantSession row, or the prediction path's SessionCheck."""

    @property
    def status(self) -> str: ...

    @property
    def consented(self) -> bool: ...


def check_writable(sess: SessionLike) -> None:
    if sess.status == SessionStatus.WITHDRAWN:
        raise Forbidden("this session was withdrawn; nothing more is recorded")


def check_open(sess: SessionLike, what: str) -> None:
    """New rows (not retries of stored ones) need consent and an unfinished session."""
    if not sess.consented:
        raise Conflict(f"consent is not recorded yet; {what} refused")
    if sess.status != SessionStatus.IN_PROGRESS:
        raise Conflict(f"the session is {sess.status}; {what} refused")

"""Signed, expiring tokens of the entry: the pre-consent entry token (cookie `pl_entry`) and the
pilot link's token. Both are itsdangerous signatures with the app's secret key, each under its own
salt, so one can never be passed off as the other.

The entry token holds who arrived (the link's ids, the pilot flag) and a random nonce; nothing is
stored before consent. The session token the consent creates is derived from that nonce
(`session_token`), so a retried or double-clicked consent lands on the same session and the same
cookie (docs/api.md "Identity").
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import uuid
from dataclasses import asdict, dataclass

from itsdangerous import BadSignature, SignatureExpired, URLSafeTimedSerializer

ENTRY_COOKIE = "pl_entry"
ENTRY_MAX_AGE_S = 6 * 3600  # consent within 6 hours of opening the link, else open it again
PILOT_PREFIX = "pilot-"


class LinkRefused(Exception):
    """A token that is forged, malformed or expired; `expired` tells which (for the message)."""

    def __init__(self, expired: bool) -> None:
        self.expired = expired
        super().__init__("expired" if expired else "invalid")


@dataclass(frozen=True)
class EntryTicket:
    """What the entry token carries: the link's ids and the pilot flag, no database row."""

    external_id: str
    prolific_pid: str | None
    prolific_study_id: str | None
    prolific_session_id: str | None
    pilot: bool
    nonce: str
    study: str = ""  # the slug of a /s/{slug}/ entry, "" for the default study's (at /)


class Links:
    """Signs and checks the entry and pilot tokens with one secret key."""

    def __init__(self, secret_key: str) -> None:
        self._secret = secret_key.encode("utf-8")
        self._entry = URLSafeTimedSerializer(secret_key, salt="predictability-lab entry")
        self._pilot = URLSafeTimedSerializer(secret_key, salt="predictability-lab pilot link")

    # ---- the entry token ------------------------------------------------------------------

    def new_ticket(
        self,
        external_id: str | None,
        *,
        prolific_pid: str | None = None,
        prolific_study_id: str | None = None,
        prolific_session_id: str | None = None,
        pilot: bool = False,
        study: str = "",
    ) -> EntryTicket:
        """A ticket for a new arrival; no id in the link gets an anonymous id now, so that a
        retried consent names the same participant."""
        return EntryTicket(
            external_id=external_id or f"anon-{uuid.uuid4()}",
            prolific_pid=prolific_pid,
            prolific_study_id=prolific_study_id,
            prolific_session_id=prolific_session_id,
            pilot=pilot,
            nonce=secrets.token_urlsafe(16),
            study=study,
        )

    def entry_token(self, ticket: EntryTicket) -> str:
        return self._entry.dumps(asdict(ticket))

    def read_entry(
        self, token: str | None, max_age_s: int = ENTRY_MAX_AGE_S, study: str = ""
    ) -> EntryTicket | None:
        """The ticket of a valid entry cookie of `study` ("" the default), else None (missing,
        forged, expired or another study's alike)."""
        if not token:
            return None
        try:
            data = self._entry.loads(token, max_age=max_age_s)
            ticket = EntryTicket(**data)
        except (BadSignature, TypeError):
            return None
        return ticket if ticket.study == study else None

    def session_token(self, ticket: EntryTicket) -> str:
        """The session cookie's token made by consenting with this ticket: the same every time."""
        digest = hmac.new(self._secret, b"session:" + ticket.nonce.encode(), hashlib.sha256)
        return digest.hexdigest()

    # ---- the pilot link -------------------------------------------------------------------

    def pilot_link(self, study: str = "") -> str:
        """A new pilot link (a path with its query): its own participant id and a signed token
        naming that id (and the study's slug, for /s/{slug}/: a link works for its study only)."""
        participant = f"{PILOT_PREFIX}{secrets.token_hex(6)}"
        base = f"/s/{study}" if study else ""
        token = self._pilot.dumps(_pilot_name(participant, study))
        return f"{base}/?participant={participant}&pilot={token}"

    def check_pilot(
        self, token: str, participant: str | None, max_age_s: int, study: str = ""
    ) -> None:
        """Raises LinkRefused unless `token` was signed by this app for `participant` (of
        `study`) within max_age_s."""
        if participant is not None:
            participant = _pilot_name(participant, study)
        try:
            named = self._pilot.loads(token, max_age=max_age_s)
        except SignatureExpired as e:
            raise LinkRefused(expired=True) from e
        except BadSignature as e:
            raise LinkRefused(expired=False) from e
        if not isinstance(named, str) or named != participant:
            raise LinkRefused(expired=False)


def _pilot_name(participant: str, study: str) -> str:
    """What a pilot token signs: the participant id, prefixed by its study's slug for
    /s/{slug}/ links (the default study's links sign the id alone, as before)."""
    return f"{study}/{participant}" if study else participant

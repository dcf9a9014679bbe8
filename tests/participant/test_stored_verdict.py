"""idempotency.stored_verdict: retry, conflict or new, from the rows already stored (no DB)."""

from __future__ import annotations

from datetime import UTC, datetime
from types import SimpleNamespace
from typing import Any

from server.participant.idempotency import Ack, stored_verdict

RECEIVED = datetime(2026, 12, 15, 12, 0, 0, tzinfo=UTC)


def row(client_id: str, session_id: int = 1, payload_hash: str = "h") -> Any:
    return SimpleNamespace(
        client_id=client_id, session_id=session_id, payload_hash=payload_hash, received_at=RECEIVED
    )


def verdict(
    found_by_client_id: Any, found_by_natural_key: Any, **overrides: Any
) -> Ack | str | None:
    """stored_verdict with these rows found by the two lookups (None: no row)."""
    args: dict[str, Any] = dict(
        by_client_id=lambda: found_by_client_id,
        by_natural_key=lambda: found_by_natural_key,
        client_id="c1",
        session_id=1,
        submitted_hash="h",
        stored_hash=lambda r: r.payload_hash,
        natural_key="step=3",
    )
    args.update(overrides)
    return stored_verdict(**args)


def test_nothing_stored_is_new() -> None:
    assert verdict(None, None) is None
    assert verdict(None, None, by_natural_key=None) is None


def test_a_retry_gets_the_original_acknowledgement() -> None:
    assert verdict(row("c1"), None) == Ack("c1", "2026-12-15T12:00:00.000000+00:00")


def test_the_same_client_id_with_another_payload_is_a_conflict() -> None:
    assert verdict(row("c1", payload_hash="other"), None) == (
        "this client_id is already stored with another payload"
    )


def test_the_same_client_id_in_another_session_is_a_conflict() -> None:
    assert isinstance(verdict(row("c1", session_id=2), None), str)


def test_another_response_at_the_same_place_is_a_conflict_naming_it() -> None:
    assert verdict(None, row("c2")) == "another response is already stored for step=3"


def test_a_concurrent_retry_found_by_natural_key_is_still_a_retry() -> None:
    """Committed between the two lookups: found by natural key with this very client_id."""
    assert verdict(None, row("c1")) == Ack("c1", "2026-12-15T12:00:00.000000+00:00")


def test_the_natural_key_is_not_looked_up_when_the_client_id_is_found() -> None:
    def fail() -> Any:
        raise AssertionError("natural key looked up")

    assert isinstance(verdict(row("c1"), None, by_natural_key=fail), Ack)

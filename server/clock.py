"""The server's one clock and its one timestamp format: UTC, ISO 8601 with microseconds."""

from __future__ import annotations

from datetime import UTC, datetime


def utcnow() -> datetime:
    return datetime.now(UTC)


def as_utc(dt: datetime | None) -> datetime | None:
    """SQLite returns naive datetimes for timezone-aware columns; they were stored as UTC."""
    if dt is None:
        return None
    return dt if dt.tzinfo is not None else dt.replace(tzinfo=UTC)


def iso(dt: datetime) -> str:
    """UTC ISO 8601 with microseconds, the same string for a fresh value and one read back
    (SQLite returns naive datetimes, PostgreSQL returns them in the connection's time zone)."""
    aware = as_utc(dt)
    assert aware is not None
    return aware.astimezone(UTC).isoformat(timespec="microseconds")


def iso_or_none(dt: datetime | None) -> str | None:
    return None if dt is None else iso(dt)

"""Database faults: errors that say the database cannot take writes right now (a read-only or
unwritable file, a full disk, a lost connection, a revoked privilege), as opposed to a refusal of
one operation (a constraint, a bad value). A fault is answered 503 (retry later, nothing was
acknowledged); a refusal is the operation's own answer.

Both kinds arrive as DBAPI exceptions, wrapped by SQLAlchemy or raw (the prediction path runs
statements on the DBAPI cursor, server/db/dbapi.py), so everything here unwraps first.
"""

from __future__ import annotations

import sqlalchemy.exc

# sqlite3 error names (Python 3.11+: exc.sqlite_errorname) that mean the file or the disk, not the
# statement: read-only (SQLite opens an unwritable file read-only without saying so), I/O errors,
# a full disk, a file it cannot open, a lock held past the busy timeout, a damaged file.
_SQLITE_FAULTS = (
    "SQLITE_READONLY",
    "SQLITE_IOERR",
    "SQLITE_FULL",
    "SQLITE_CANTOPEN",
    "SQLITE_PERM",
    "SQLITE_BUSY",
    "SQLITE_LOCKED",
    "SQLITE_NOMEM",
    "SQLITE_PROTOCOL",
    "SQLITE_CORRUPT",
    "SQLITE_NOTADB",
)
# Of those, the ones that stay with a connection opened during the fault: it must be replaced.
_SQLITE_STALE = ("SQLITE_READONLY", "SQLITE_IOERR", "SQLITE_CANTOPEN", "SQLITE_NOTADB")
# PostgreSQL SQLSTATE: classes 08 (connection), 40 (serialization failure, deadlock), 53
# (insufficient resources: disk full), 57 (operator intervention: shutdown), 58 (I/O); and
# 25006 (a read-only transaction: default_transaction_read_only, a standby), 42501 (a revoked
# privilege), 55P03 (lock not available).
_PG_FAULT_CLASSES = ("08", "40", "53", "57", "58")
_PG_FAULT_STATES = ("25006", "42501", "55P03")
# 25006 stays with a connection opened while the database was read-only (the default is read at
# connect time), so such a connection must be replaced.
_PG_STALE = ("25006",)


def _driver_error(exc: BaseException) -> BaseException:
    if isinstance(exc, sqlalchemy.exc.DBAPIError) and exc.orig is not None:
        return exc.orig
    return exc


def _sqlite_name(err: BaseException) -> str | None:
    name = getattr(err, "sqlite_errorname", None)
    return name if isinstance(name, str) else None


def is_fault(exc: BaseException) -> bool:
    """Whether `exc` is the database failing (retry later), not an operation being refused."""
    if isinstance(exc, sqlalchemy.exc.DBAPIError) and exc.connection_invalidated:
        return True
    err = _driver_error(exc)
    name = _sqlite_name(err)
    if name is not None:
        return name.startswith(_SQLITE_FAULTS)
    state = getattr(err, "sqlstate", None)
    module = type(err).__module__
    if module.startswith("psycopg"):
        if isinstance(state, str):
            return state.startswith(_PG_FAULT_CLASSES) or state in _PG_FAULT_STATES
        # No SQLSTATE: the client lost the server (OperationalError) or the connection is closed.
        return any(c.__name__ in ("OperationalError", "InterfaceError") for c in type(err).__mro__)
    return False


def is_stale_connection(exc: BaseException) -> bool:
    """Whether the connection that raised `exc` must be replaced to recover (not only retried):
    SQLite's read-only fallback and I/O errors, PostgreSQL's read-only session default."""
    err = _driver_error(exc)
    name = _sqlite_name(err)
    if name is not None:
        return name.startswith(_SQLITE_STALE)
    return getattr(err, "sqlstate", None) in _PG_STALE


def reason(exc: BaseException) -> str:
    """A one-line reason for logs and /healthz: the driver's message, never the statement or its
    parameters (which hold participants' answers)."""
    err = _driver_error(exc)
    text = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    name = _sqlite_name(err) or getattr(err, "sqlstate", None)
    return f"{text} ({name})" if name else text

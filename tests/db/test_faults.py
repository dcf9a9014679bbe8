"""server/db/faults.py tells a database that cannot write from an operation refused, and the
engine's errors never carry a statement's parameters (participants' answers) into a log line."""

from __future__ import annotations

import logging
import sqlite3
import uuid
from pathlib import Path

import pytest
import sqlalchemy.exc
from sqlalchemy import text

from server.db import faults
from server.db.engine import make_engine


def sqlite_error(sql: str, path: Path, *, read_only: bool = False) -> sqlite3.Error:
    uri = f"file:{path}?mode=ro" if read_only else str(path)
    conn = sqlite3.connect(uri, uri=read_only)
    try:
        conn.execute(sql)
    except sqlite3.Error as exc:
        return exc
    finally:
        conn.close()
    raise AssertionError(f"{sql} did not fail")


def test_sqlite_read_only_is_a_stale_fault_and_a_constraint_is_not(tmp_path: Path) -> None:
    db = tmp_path / "f.sqlite3"
    setup = sqlite3.connect(db)
    setup.execute("CREATE TABLE t (id INTEGER PRIMARY KEY)")
    setup.execute("INSERT INTO t VALUES (1)")
    setup.commit()
    setup.close()
    read_only = sqlite_error("INSERT INTO t VALUES (2)", db, read_only=True)
    assert faults.is_fault(read_only) and faults.is_stale_connection(read_only)
    assert "SQLITE_READONLY" in faults.reason(read_only)
    duplicate = sqlite_error("INSERT INTO t VALUES (1)", db)
    assert not faults.is_fault(duplicate) and not faults.is_stale_connection(duplicate)
    wrapped = sqlalchemy.exc.OperationalError("INSERT", {}, read_only)
    assert faults.is_fault(wrapped)
    assert not faults.is_fault(ValueError("not a database error"))


def test_errors_never_carry_parameters(database_url: str, caplog: pytest.LogCaptureFixture) -> None:
    secret = f"answer-{uuid.uuid4().hex}"
    engine = make_engine(database_url)
    caplog.set_level(logging.DEBUG)
    try:
        with engine.begin() as conn:
            conn.execute(text("CREATE TABLE answers (id INTEGER PRIMARY KEY, comment TEXT)"))
            conn.execute(text("INSERT INTO answers VALUES (1, 'x')"))
        with pytest.raises(sqlalchemy.exc.IntegrityError) as failure:
            with engine.begin() as conn:
                conn.execute(text("INSERT INTO answers VALUES (1, :c)"), {"c": secret})
    finally:
        engine.dispose()
    assert secret not in str(failure.value)
    assert secret not in caplog.text

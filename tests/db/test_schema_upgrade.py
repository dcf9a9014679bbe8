"""create_tables on a database made by an older release: the new columns are added, data kept."""

from __future__ import annotations

import pytest
from sqlalchemy import Boolean, Column, Integer, MetaData, Table, inspect, select

from server.db.engine import add_missing_columns, create_tables, make_engine
from server.db.models import ParticipantSession


def test_missing_columns_are_added_and_rows_kept(database_url: str) -> None:
    engine = make_engine(database_url)
    create_tables(engine)
    with engine.begin() as conn:  # the sessions table as a release without `pilot` made it
        conn.exec_driver_sql(
            "DROP TABLE sessions CASCADE"
            if conn.dialect.name == "postgresql"
            else "DROP TABLE sessions"
        )
        old = MetaData()
        before = [c for c in ParticipantSession.__table__.columns if c.name != "pilot"]
        Table("sessions", old, *(Column(c.name, c.type, primary_key=c.primary_key) for c in before))
        old.create_all(conn)
        conn.exec_driver_sql(
            "INSERT INTO sessions (id, public_id, participant_id, token_hash, status)"
            " VALUES (1, 'p', 1, 'h', 'completed')"
        )
    create_tables(engine)
    columns = {c["name"] for c in inspect(engine).get_columns("sessions")}
    assert {"pilot", "consented_at", "completion_code"} <= columns
    with engine.connect() as conn:
        row = conn.execute(select(ParticipantSession.__table__)).one()
        assert row.status == "completed" and row.pilot in (False, 0)
        assert add_missing_columns(conn) == []  # nothing left to add
    engine.dispose()


def test_a_required_column_without_default_is_refused(sqlite_url: str) -> None:
    engine = make_engine(sqlite_url)
    create_tables(engine)
    strict = Table("sessions", MetaData(), Column("id", Integer, primary_key=True),
                   Column("required_flag", Boolean, nullable=False))  # fmt: skip
    with engine.begin() as conn:
        missing = [c for c in strict.columns if c.name not in
                   {c["name"] for c in inspect(conn).get_columns("sessions")}]  # fmt: skip
        assert [c.name for c in missing] == ["required_flag"]
    from server.db import engine as engine_module

    original = engine_module.Base.metadata
    try:
        engine_module.Base.metadata = strict.metadata  # type: ignore[misc]
        with engine.begin() as conn, pytest.raises(RuntimeError, match="required_flag"):
            add_missing_columns(conn)
    finally:
        engine_module.Base.metadata = original  # type: ignore[misc]
    engine.dispose()

"""Engine and sessions: SQLite in WAL mode with synchronous=FULL (an acknowledged write survives a
power loss), or PostgreSQL through APP_DATABASE_URL (postgresql+psycopg://...)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sqlalchemy import (
    Connection,
    Engine,
    String,
    Table,
    create_engine,
    event,
    inspect,
    text,
)
from sqlalchemy.engine import make_url
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.schema import CreateColumn, CreateTable

from server.db import faults
from server.db.models import Base

# Execution option read by the "begin" listener: participant calls always write (last_seen_at),
# so they take SQLite's write lock up front. A deferred transaction that reads and then writes can
# fail at once with SQLITE_BUSY when another writer committed in between; busy_timeout does not
# cover that upgrade, BEGIN IMMEDIATE does.
BEGIN_IMMEDIATE = "pl_begin_immediate"


def make_engine(url: str, *, busy_timeout_ms: int = 10_000, echo: bool = False) -> Engine:
    """An engine for `url`; SQLite connections get their pragmas from a connect listener.

    hide_parameters: an error's message (logged with its traceback) never carries the statement's
    parameters, which are participants' answers. A connection that a fault left stale is
    invalidated with the pool (_drop_stale_connections)."""
    parsed = make_url(url)
    if parsed.get_backend_name() != "sqlite":
        engine = create_engine(url, echo=echo, pool_pre_ping=True, hide_parameters=True)
        event.listen(engine, "handle_error", _drop_stale_connections)
        return engine
    if parsed.database and parsed.database != ":memory:":
        Path(parsed.database).parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(
        url,
        echo=echo,
        hide_parameters=True,
        connect_args={"check_same_thread": False, "timeout": busy_timeout_ms / 1000},
    )
    event.listen(engine, "handle_error", _drop_stale_connections)

    @event.listens_for(engine, "connect")
    def _sqlite_pragmas(dbapi_conn: Any, _record: Any) -> None:
        # pysqlite's own transaction emulation is off so that "begin" below decides BEGIN's kind.
        dbapi_conn.isolation_level = None
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=FULL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute(f"PRAGMA busy_timeout={int(busy_timeout_ms)}")
        cur.close()

    @event.listens_for(engine, "begin")
    def _sqlite_begin(conn: Any) -> None:
        immediate = conn.get_execution_options().get(BEGIN_IMMEDIATE, False)
        conn.exec_driver_sql("BEGIN IMMEDIATE" if immediate else "BEGIN")

    return engine


def _drop_stale_connections(context: Any) -> None:
    """A connection opened while the database could not be written stays unable to write after
    the fault ends (SQLite opened the file read-only; a PostgreSQL session began read-only):
    treated as a disconnect, SQLAlchemy invalidates it and every pooled connection of its age, so
    the next checkout connects afresh."""
    if faults.is_stale_connection(context.original_exception):
        context.is_disconnect = True


def make_sessionmakers(engine: Engine) -> tuple[sessionmaker[Session], sessionmaker[Session]]:
    """(write, read): write sessions take SQLite's write lock at BEGIN; read sessions do not."""
    write_engine = engine.execution_options(**{BEGIN_IMMEDIATE: True})
    write = sessionmaker(bind=write_engine, expire_on_commit=False)
    read = sessionmaker(bind=engine, expire_on_commit=False)
    return write, read


# pg_advisory_xact_lock key: one startup at a time creates the tables.
_CREATE_TABLES_LOCK = 7_099_999


def create_tables(engine: Engine) -> None:
    """Create every table of server.db.models that does not exist yet, and add the columns a
    newer release declares to tables that do (add_missing_columns); then the two in-place
    changes that only ever accept more: a longer VARCHAR (widen_columns) and a NOT NULL a newer
    release dropped (relax_not_null). Nothing stored is changed by any of them.

    Several workers start at once. Without a lock two of them can both see a table missing and
    the second CREATE fails, killing that worker: PostgreSQL takes an advisory lock, SQLite the
    write lock up front (BEGIN IMMEDIATE: a deferred transaction that read first could not wait
    for it, it would fail at once with "database is locked").
    """
    with engine.execution_options(**{BEGIN_IMMEDIATE: True}).begin() as conn:
        if conn.dialect.name == "postgresql":
            conn.execute(text("SELECT pg_advisory_xact_lock(:k)"), {"k": _CREATE_TABLES_LOCK})
        Base.metadata.create_all(conn)
        add_missing_columns(conn)
        widen_columns(conn)
        relax_not_null(conn)


def add_missing_columns(conn: Connection) -> list[str]:
    """ALTER TABLE ... ADD COLUMN for every model column an existing table lacks; the names added.

    The only schema change a release may make to a table with data: a new column that is
    nullable or has a server_default (anything else is refused here, before any data is
    touched). Columns are never renamed, retyped or dropped.
    """
    inspector = inspect(conn)
    added: list[str] = []
    for table in Base.metadata.sorted_tables:
        present = {c["name"] for c in inspector.get_columns(table.name)}
        for column in table.columns:
            if column.name in present:
                continue
            if not column.nullable and column.server_default is None:
                raise RuntimeError(
                    f"{table.name}.{column.name}: a new column needs nullable=True or a "
                    "server_default to be added to an existing table"
                )
            ddl = CreateColumn(column).compile(dialect=conn.dialect)
            conn.execute(text(f"ALTER TABLE {table.name} ADD COLUMN {ddl}"))
            added.append(f"{table.name}.{column.name}")
    return added


def widen_columns(conn: Connection) -> list[str]:
    """ALTER COLUMN ... TYPE VARCHAR(n) where the model's String is longer than the database's
    (predictions.predicted_action: 5 -> 12 for "turn_right"); the names widened.

    PostgreSQL only: it enforces VARCHAR lengths, SQLite does not (its VARCHAR(5) already stores
    "turn_right"). Widening a VARCHAR is a catalog change on PostgreSQL (no table rewrite, every
    stored value is still valid); a model column shorter than the database's is left alone,
    never narrowed.
    """
    if conn.dialect.name != "postgresql":
        return []
    inspector = inspect(conn)
    widened: list[str] = []
    for table in Base.metadata.sorted_tables:
        present = {c["name"]: c["type"] for c in inspector.get_columns(table.name)}
        for column in table.columns:
            want = getattr(column.type, "length", None)
            have = getattr(present.get(column.name), "length", None)
            if not isinstance(column.type, String) or want is None or have is None:
                continue
            if want > have:
                conn.execute(
                    text(
                        f'ALTER TABLE {table.name} ALTER COLUMN "{column.name}"'
                        f" TYPE VARCHAR({int(want)})"
                    )
                )
                widened.append(f"{table.name}.{column.name}")
    return widened


def relax_not_null(conn: Connection) -> list[str]:
    """Drop NOT NULL where the model now declares a column nullable (questionnaire_responses'
    paper items, NULL in a study that does not ask them); the names relaxed.

    PostgreSQL: ALTER COLUMN ... DROP NOT NULL. SQLite cannot alter a column: the table is rebuilt
    in this transaction (the model's table created under a temporary name, every row copied,
    the old table dropped, the new one renamed; SQLite's documented procedure), which is only
    done for a table no other table references, so that no foreign key can point at a
    half-built table. A failure rolls the whole transaction back: the old table stays as it was.
    """
    inspector = inspect(conn)
    relaxed: list[str] = []
    for table in Base.metadata.sorted_tables:
        present = {c["name"]: c for c in inspector.get_columns(table.name)}
        loosen = [
            c.name
            for c in table.columns
            if c.nullable and not c.primary_key and c.name in present
            and not present[c.name]["nullable"]
        ]  # fmt: skip
        if not loosen:
            continue
        if conn.dialect.name == "postgresql":
            for name in loosen:
                conn.execute(text(f'ALTER TABLE {table.name} ALTER COLUMN "{name}" DROP NOT NULL'))
        else:
            _rebuild_sqlite_table(conn, table, list(present))
        relaxed += [f"{table.name}.{name}" for name in loosen]
    return relaxed


def _rebuild_sqlite_table(conn: Connection, table: Table, present: list[str]) -> None:
    referenced_by = [
        t.name
        for t in Base.metadata.sorted_tables
        for fk in t.foreign_keys
        if fk.column.table is table and t is not table
    ]
    if referenced_by:
        raise RuntimeError(
            f"{table.name}: cannot rebuild a table that {', '.join(referenced_by)} reference(s)"
        )
    temporary = f"{table.name}__rebuild"
    ddl = str(CreateTable(table).compile(dialect=conn.dialect))
    head = f"CREATE TABLE {table.name} "
    if not ddl.lstrip().startswith(head):
        raise RuntimeError(f"{table.name}: unexpected DDL {ddl[:80]!r}")
    conn.execute(text(ddl.lstrip().replace(head, f"CREATE TABLE {temporary} ", 1)))
    columns = ", ".join(f'"{c.name}"' for c in table.columns if c.name in present)
    try:
        conn.execute(
            text(f"INSERT INTO {temporary} ({columns}) SELECT {columns} FROM {table.name}")
        )
    except IntegrityError as exc:  # the whole upgrade rolls back: nothing is lost
        raise RuntimeError(
            f"{table.name}: its rows do not fit the rebuilt table (a row whose session is gone?),"
            f" nothing was changed: {exc.orig}"
        ) from exc
    conn.execute(text(f"DROP TABLE {table.name}"))
    conn.execute(text(f"ALTER TABLE {temporary} RENAME TO {table.name}"))
    for index in table.indexes:
        index.create(conn)


def sqlite_pragmas(engine: Engine) -> dict[str, Any]:
    """The pragmas in force on a fresh connection (tests and the admin's health page read them)."""
    with engine.connect() as conn:
        return {
            name: conn.exec_driver_sql(f"PRAGMA {name}").scalar()
            for name in ("journal_mode", "synchronous", "foreign_keys", "busy_timeout")
        }

"""Core statements compiled once per dialect and run straight on the DBAPI cursor.

For the prediction path only (server/participant/predictions.py): there, SQLAlchemy's
per-execute work (building the execution context, caching keys, result objects) cost about
120 µs of a 155 µs operation,
measured in-process (docs/benchmarks.md, Load). Everything else keeps using SQLAlchemy.
The statements are still written and compiled by SQLAlchemy, so the SQL, the dialect's
paramstyle and the columns' bind conversions (SQLite's datetime strings, booleans) are its own.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any, cast

from sqlalchemy import Connection, Table
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.engine import Dialect
from sqlalchemy.sql.compiler import SQLCompiler
from sqlalchemy.sql.expression import ClauseElement


class CompiledStatement:
    """`statement` compiled for `dialect`; execute() takes the same dict SQLAlchemy would."""

    def __init__(
        self, statement: ClauseElement, dialect: Dialect, column_keys: Sequence[str] | None = None
    ) -> None:
        compiled = cast(
            SQLCompiler,
            statement.compile(
                dialect=dialect, column_keys=list(column_keys) if column_keys else None
            ),
        )
        self.sql = compiled.string
        self._pipelined = dialect.driver == "psycopg"
        self._order = tuple(compiled.positiontup or ()) if compiled.positional else None
        self._processors = {}
        for name, bind in compiled.binds.items():
            process = dialect.type_descriptor(bind.type).bind_processor(dialect)
            if process is not None:
                self._processors[name] = process

    def parameters(self, values: Mapping[str, Any]) -> Sequence[Any] | Mapping[str, Any]:
        if self._processors:
            values = {
                k: (self._processors[k](v) if k in self._processors else v)
                for k, v in values.items()
            }
        if self._order is not None:
            return tuple(values[k] for k in self._order)
        return values

    def execute(self, cursor: Any, values: Mapping[str, Any]) -> Any:
        cursor.execute(self.sql, self.parameters(values))
        return cursor

    def inserted_each(self, cursor: Any, rows: Sequence[Mapping[str, Any]]) -> list[bool]:
        """Run an INSERT once per row; whether each stored its row.

        On psycopg the statement must have a RETURNING clause: all rows go in one executemany,
        which psycopg pipelines (one round trip, where one execute each cost one round trip per
        row), and each row's result set is empty if nothing was stored. Elsewhere (SQLite,
        in-process) one execute per row and its rowcount.
        """
        if not rows:
            return []
        if self._pipelined:
            cursor.executemany(self.sql, [self.parameters(r) for r in rows], returning=True)
            stored = []
            while True:
                stored.append(cursor.fetchone() is not None)
                if not cursor.nextset():
                    break
            return stored
        return [self.execute(cursor, r).rowcount == 1 for r in rows]


def insert_or_ignore(dialect: Dialect, table: Table) -> Any:
    """INSERT ... ON CONFLICT DO NOTHING: a row refused by any UNIQUE constraint is skipped, and
    the cursor's rowcount is 0 instead of an IntegrityError."""
    module = postgresql if dialect.name == "postgresql" else sqlite
    return module.insert(table).on_conflict_do_nothing()


def cursor(conn: Connection) -> Any:
    """A DBAPI cursor on `conn`'s connection, inside the transaction `conn` has open."""
    return conn.connection.dbapi_connection.cursor()  # type: ignore[union-attr]


@contextmanager
def savepoint(cur: Any, name: str) -> Iterator[None]:
    """SAVEPOINT ... RELEASE on a raw cursor, or ROLLBACK TO on an exception (which propagates)."""
    cur.execute(f"SAVEPOINT {name}")
    try:
        yield
    except BaseException:
        cur.execute(f"ROLLBACK TO SAVEPOINT {name}")
        cur.execute(f"RELEASE SAVEPOINT {name}")
        raise
    cur.execute(f"RELEASE SAVEPOINT {name}")

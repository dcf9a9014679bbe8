"""Group commit: one writer thread owns one write connection and commits queued operations in
batches, one transaction (one fsync on SQLite) per batch (docs/benchmarks.md, Load).

An operation is a function of a Connection; it may run more than once (see _transaction), so it
must not act outside the database before its result is delivered. An operation may also have a
`group(conn, ops) -> [result or None]` function that does the common case of many at once. One
that raises (a 422, a 403, an IntegrityError) is rolled back alone and the rest of the batch still
commits. One that must refuse yet keep what it wrote returns RaiseAfterCommit(error): the batch
commits and its submitter gets `error` raised (the only place that rule lives). No future is
resolved before its batch's COMMIT has returned: an acknowledgement still means the row is
durable. If the COMMIT fails, every operation of the batch gets CommitFailed
(nothing of it was acknowledged; the client retries with the same client_id, which idempotency
makes safe).

A database fault (server/db/faults.py: the file became unwritable, the disk is full, the connection
was lost, a privilege was revoked) is the same as a failed COMMIT wherever it is raised, in an
operation or at COMMIT: the whole batch gets CommitFailed and the connection is replaced, so a
connection opened during the fault (SQLite silently opens an unwritable file read-only; a
PostgreSQL session opened read-only stays so) never outlives it. The writer keeps the outcome
of its latest batch (`health`), which /healthz reports.
"""

from __future__ import annotations

import asyncio
import logging
import queue
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from sqlalchemy import Connection, Engine
from sqlalchemy.orm import Session

from server.db import dbapi, faults
from server.db.engine import BEGIN_IMMEDIATE

log = logging.getLogger(__name__)

T = TypeVar("T")
Op = Callable[[Connection], Any]
# (operation, the submitting event loop, the future it awaits there)
_Item = tuple[Op, asyncio.AbstractEventLoop, "asyncio.Future[Any]"]
# (future, result, exception): what one operation came to, and the loop its future belongs to
_Outcome = tuple["asyncio.Future[Any]", Any, BaseException | None]
_LoopOutcome = tuple[asyncio.AbstractEventLoop, "asyncio.Future[Any]", Any, BaseException | None]


@dataclass(frozen=True)
class RaiseAfterCommit:
    """What an operation returns to refuse its request while keeping what it wrote first (a 409's
    submission_conflicts row): the batch commits, then `error` is raised to the submitter.
    Raising instead would roll the operation back, row and all."""

    error: Exception


def session_op(
    fn: Callable[[Session], T], *, keep_on: tuple[type[Exception], ...] = ()
) -> Callable[[Connection], T | RaiseAfterCommit]:
    """An operation running fn(Session) on the writer's connection, for the ORM-shaped writes.

    The Session works inside its own SAVEPOINT (join_transaction_mode="create_savepoint"): its
    commit() releases it, so what fn committed joins the batch's transaction, and what it had not
    committed is rolled back when it closes. An exception of a `keep_on` type becomes a
    RaiseAfterCommit: what fn committed before raising it stays.
    """

    def op(conn: Connection) -> T | RaiseAfterCommit:
        with Session(
            bind=conn, join_transaction_mode="create_savepoint", expire_on_commit=False
        ) as db:
            try:
                return fn(db)
            except keep_on as exc:
                return RaiseAfterCommit(exc)

    return op


class CommitFailed(Exception):
    """The batch's COMMIT (or BEGIN) failed, or the database faulted: nothing of it is
    acknowledged; retry."""


@dataclass(frozen=True)
class BatchOutcome:
    """What the writer's latest batch came to: committed (error None) or not, and when
    (time.monotonic())."""

    at: float
    error: str | None = None


class Writer:
    """Runs submitted operations on one connection, `max_batch` at most per transaction."""

    def __init__(self, engine: Engine, *, max_batch: int = 64, linger_s: float = 0.001) -> None:
        # SQLite: BEGIN IMMEDIATE, so the write lock is taken up front and never upgraded mid-batch.
        self._engine = engine.execution_options(**{BEGIN_IMMEDIATE: True})
        self.max_batch = max_batch
        # A short wait after the first operation lets concurrent requests join its batch.
        self.linger_s = linger_s
        self._queue: queue.SimpleQueue[_Item | None] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._conn: Connection | None = None
        # Read on every submit: a plain flag, where Thread.is_alive() took a lock each time.
        self._running = False
        # Written by the writer thread only; one reference assignment, read by /healthz.
        self.health: BatchOutcome | None = None

    @property
    def running(self) -> bool:
        return self._running

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="pl-writer", daemon=True)
        self._running = True
        self._thread.start()

    def stop(self, timeout: float = 30.0) -> None:
        """Finish what is queued, then close the connection."""
        if self._thread is None:
            return
        self._queue.put(None)
        self._thread.join(timeout)
        self._thread = None

    async def submit(self, op: Callable[[Connection], T | RaiseAfterCommit]) -> T:
        """op's result once its batch is committed; its exception (raised, or returned as a
        RaiseAfterCommit), or CommitFailed."""
        if not self._running:
            raise CommitFailed("the writer is not running")
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[T | RaiseAfterCommit] = loop.create_future()
        self._queue.put((op, loop, fut))
        result = await fut
        if isinstance(result, RaiseAfterCommit):
            raise result.error
        return result

    # ---- the writer thread ----------------------------------------------------------------------

    def _run(self) -> None:
        stopping = False
        try:
            while not stopping:
                batch, stopping = self._take()
                if batch:
                    self._write(batch)
        finally:
            self._running = False
        self._close()
        # Anything submitted while stopping was never run: say so rather than leave it waiting.
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if item is not None:
                _resolve_soon([(item[1], item[2], None, CommitFailed("the writer stopped"))])

    def _take(self) -> tuple[list[_Item], bool]:
        """(batch, stop requested): blocks for the first operation, then gathers up to max_batch."""
        first = self._queue.get()
        if first is None:
            return [], True
        batch = [first]
        deadline = time.monotonic() + self.linger_s
        while len(batch) < self.max_batch:
            try:
                remaining = deadline - time.monotonic()
                if remaining > 0:
                    item = self._queue.get(timeout=remaining)
                else:
                    item = self._queue.get_nowait()
            except queue.Empty:
                break
            if item is None:
                return batch, True
            batch.append(item)
        return batch, False

    def _write(self, batch: list[_Item]) -> None:
        # A request whose client went away was cancelled: skip it (its retry is idempotent anyway).
        # Reading done() from this thread can race with a cancellation; then the op just runs.
        live = [item for item in batch if not item[2].done()]
        if not live:
            return
        try:
            conn = self._connection()
            outcomes = self._transaction(conn, live, isolated=False)
            if outcomes is None:
                # An operation raised: run the batch again, this time each in its own savepoint.
                outcomes = self._transaction(conn, live, isolated=True)
                assert outcomes is not None
        except Exception as exc:
            why = faults.reason(exc)
            self.health = BatchOutcome(time.monotonic(), why)
            if faults.is_fault(exc):  # expected in operation: one line, the reason only
                log.error("writer: a batch of %d failed, none acknowledged: %s", len(live), why)
            else:
                log.exception("writer: a batch of %d failed; none of it is acknowledged", len(live))
            self._discard()
            _resolve_soon([(loop, fut, None, CommitFailed(why)) for _op, loop, fut in live])
            return
        self.health = BatchOutcome(time.monotonic())
        # Only now, after COMMIT returned, may anyone learn of these results.
        _resolve_soon(outcomes)

    @staticmethod
    def _transaction(
        conn: Connection, live: list[_Item], *, isolated: bool
    ) -> list[_LoopOutcome] | None:
        """Run `live` in one transaction and commit it.

        Not isolated: operations with a `group` function first go through it together (the
        group answers those it could do, in one statement where the database allows), and the
        first operation to raise rolls it all back (None). That is the common batch, where none
        raises. Isolated, each runs alone inside a SAVEPOINT, and one that raises is rolled back
        alone while the others commit.
        """
        outcomes: list[_LoopOutcome] = []
        tx = conn.begin()
        try:
            done = {} if isolated else _run_groups(conn, [op for op, _loop, _fut in live])
        except Exception as exc:
            if faults.is_fault(exc):
                raise  # the whole batch fails: _write answers CommitFailed, a new connection
            tx.rollback()
            return None
        cur = dbapi.cursor(conn)
        for i, (op, loop, fut) in enumerate(live):
            if i in done:
                outcomes.append((loop, fut, done[i], None))
                continue
            try:
                if isolated:
                    with dbapi.savepoint(cur, "pl_op"):
                        result = op(conn)
                else:
                    result = op(conn)
            except Exception as exc:
                if faults.is_fault(exc):
                    raise  # not this operation's refusal: the database cannot write
                if not isolated:
                    tx.rollback()
                    return None
                outcomes.append((loop, fut, None, exc))
            else:
                outcomes.append((loop, fut, result, None))
        tx.commit()
        return outcomes

    def _connection(self) -> Connection:
        if self._conn is None:
            self._conn = self._engine.connect()
        return self._conn

    def _discard(self) -> None:
        """Drop the connection after a failure (closing it rolls back whatever was left open)."""
        if self._conn is None:
            return
        try:
            self._conn.invalidate()
            self._conn.close()
        except Exception:
            log.exception("writer: closing the failed connection")
        self._conn = None

    def _close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None


def _run_groups(conn: Connection, ops: list[Op]) -> dict[int, Any]:
    """{index: result} of the operations their `group` function answered."""
    groups: dict[Callable[..., list[Any]], list[int]] = defaultdict(list)
    for i, op in enumerate(ops):
        group = getattr(op, "group", None)
        if group is not None:
            groups[group].append(i)
    done: dict[int, Any] = {}
    for group, indices in groups.items():
        results = group(conn, [ops[i] for i in indices])
        done.update((i, r) for i, r in zip(indices, results, strict=True) if r is not None)
    return done


def _resolve_soon(outcomes: list[_LoopOutcome]) -> None:
    """Hand each outcome to its future, with one wake-up per event loop rather than per future."""
    by_loop: dict[asyncio.AbstractEventLoop, list[_Outcome]] = defaultdict(list)
    for loop, fut, result, error in outcomes:
        by_loop[loop].append((fut, result, error))
    for loop, items in by_loop.items():
        try:
            loop.call_soon_threadsafe(_resolve, items)
        except RuntimeError:  # that loop is closed: nobody is waiting any more
            pass


def _resolve(items: list[_Outcome]) -> None:
    for fut, result, error in items:
        if fut.done():  # cancelled meanwhile
            continue
        if error is None:
            fut.set_result(result)
        else:
            fut.set_exception(error)

"""POST /api/predictions, the hot path: the writer operation (PredictionOp), which fills and
reads the HotPathCache (server/participant/cache.py).

The common case is one statement per prediction, run for a whole batch at once on the DBAPI
cursor (server/db/dbapi.py); only the first prediction of a maze or a refused row takes the full
path, whose rules (401/403/409, duplicates answered with their original acknowledgement) are
those of every other participant write (server/participant/writes.py, idempotency.py, gates.py).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import datetime
from typing import Any, cast

from sqlalchemy import (
    Connection,
    Integer,
    Table,
    bindparam,
    exists,
    insert,
    literal_column,
    or_,
    select,
    update,
)

from server.clock import iso, utcnow
from server.db import dbapi
from server.db.models import (
    Participant,
    ParticipantSession,
    Prediction,
    SessionStatus,
    SubmissionConflict,
    Trial,
)
from server.db.writer import RaiseAfterCommit
from server.errors import Conflict, FieldError, Unauthorized
from server.participant.cache import CachedTrajectory, HotPathCache, HotTarget
from server.participant.gates import check_open, check_writable
from server.participant.idempotency import Ack, payload_hash, stored_verdict
from server.participant.schemas import PredictionIn
from server.study.runtime import StudyRuntime
from server.tokens import hash_token

log = logging.getLogger(__name__)

# last_seen_at only feeds "abandoned" (minutes) and the admin's lists: 10 s of grain is plenty, and
# it spares one UPDATE per prediction.
TOUCH_EVERY_S = 10.0

_sessions = cast(Table, ParticipantSession.__table__)
_participants = cast(Table, Participant.__table__)
_trials = cast(Table, Trial.__table__)
_predictions = cast(Table, Prediction.__table__)
_conflicts = cast(Table, SubmissionConflict.__table__)


@dataclass(frozen=True)
class SessionCheck:
    """The columns of a session the prediction path checks when a row is refused."""

    id: int
    public_id: str
    status: str
    consented: bool


_SELECT_HOT_SESSION = (
    select(
        _sessions.c.id,
        _sessions.c.public_id,
        _sessions.c.status,
        _sessions.c.consented_at.is_not(None),
    )
    .join(_participants, _participants.c.id == _sessions.c.participant_id)
    .where(
        _sessions.c.token_hash == bindparam("token_hash"),
        _participants.c.study_id == bindparam("study_id"),
    )
)
# Every column but session_id comes from the request; session_id is the session's own, and the
# row is inserted only while that session has this token, consent and status in_progress.
_PREDICTION_VALUES = (
    "client_id", "trajectory_id", "step", "cell", "predicted_action", "robot_action", "correct",
    "rt_ms", "onset_ts", "key_ts", "time_origin", "early_presses", "payload_hash", "received_at",
    "state",
)  # fmt: skip


def _insert_prediction(dialect: Any) -> Any:
    """INSERT INTO predictions (...) SELECT :values..., sessions.id FROM sessions WHERE the session
    is this token's and open, skipping a row a UNIQUE constraint refuses (ON CONFLICT DO NOTHING)
    instead of raising: on PostgreSQL an error would abort the transaction, so every insert would
    need a savepoint, two more round trips. rowcount 1: stored; 0: take the full path."""
    s = _sessions.c
    values = [bindparam(name, type_=_predictions.c[name].type) for name in _PREDICTION_VALUES]
    earlier = _predictions.alias("earlier")
    rows = select(*values, s.id).where(
        s.id == bindparam("target_session_id"),
        s.token_hash == bindparam("token_hash"),
        s.status == literal_column(f"'{SessionStatus.IN_PROGRESS}'"),
        s.consented_at.is_not(None),
        # Steps in order: step k only once step k-1 is stored, else a prediction sent ahead would
        # reveal a later cell, and from it the move asked before (docs/api.md "Reveal").
        or_(
            bindparam("previous_step", type_=Integer) < literal_column("0"),
            exists().where(
                earlier.c.trajectory_id == bindparam("trajectory_id"),
                earlier.c.step == bindparam("previous_step", type_=Integer),
            ),
        ),
    )
    statement = dbapi.insert_or_ignore(dialect, _predictions).from_select(
        [*_PREDICTION_VALUES, "session_id"], rows
    )
    # PostgreSQL runs a batch's rows as one pipelined executemany, whose RETURNING says which
    # were stored (dbapi.CompiledStatement.inserted_each).
    return statement.returning(_predictions.c.id) if dialect.name == "postgresql" else statement


@dataclass(frozen=True)
class _HotStatements:
    """The statements of the prediction path, compiled once per dialect (server/db/dbapi.py)."""

    select_session: dbapi.CompiledStatement
    insert_prediction: dbapi.CompiledStatement


_hot_statements_by_dialect: dict[tuple[str, str], _HotStatements] = {}


def _hot_statements(conn: Connection) -> _HotStatements:
    key = (conn.dialect.name, conn.dialect.driver)
    hot = _hot_statements_by_dialect.get(key)
    if hot is None:
        hot = _hot_statements_by_dialect[key] = _HotStatements(
            dbapi.CompiledStatement(_SELECT_HOT_SESSION, conn.dialect),
            dbapi.CompiledStatement(_insert_prediction(conn.dialect), conn.dialect),
        )
    return hot


def _hot_session(
    cur: Any, hot: _HotStatements, runtime: StudyRuntime, token_hash: str
) -> SessionCheck:
    values = {"token_hash": token_hash, "study_id": runtime.study_id}
    row = hot.select_session.execute(cur, values).fetchone()
    if row is None:
        raise Unauthorized.no_session()
    session_id, public_id, status, consented = row
    return SessionCheck(session_id, public_id, status, bool(consented))


def _hot_target(
    conn: Connection, cache: HotPathCache, sess: SessionCheck, token_hash: str, body: PredictionIn
) -> HotTarget:
    """The maze's target, after caching every maze of the session (one query, not one per maze)."""
    t = _trials.c
    rows = conn.execute(
        select(t.id, t.block, t.maze_position, t.cells, t.actions, t.states).where(
            t.session_id == sess.id
        )
    ).all()
    cache.remember(token_hash, sess.id, sess.public_id, rows)
    target = cache.target(token_hash, body.block, body.maze_position)
    if target is not None:
        return target
    if all(row.block != body.block for row in rows):
        raise FieldError("block", f"block {body.block} is not a block of this session")
    raise FieldError(
        "maze_position", f"block {body.block} has no maze at position {body.maze_position}"
    )


def _hot_touch(
    conn: Connection, cache: HotPathCache, targets: Iterable[HotTarget], now: datetime
) -> None:
    """last_seen_at = now for those sessions not touched in the last TOUCH_EVERY_S, in one UPDATE
    (at the start of a phase every session is due at once: one statement each made a burst)."""
    # If the batch then fails to commit, this touch is lost: the next one lands TOUCH_EVERY_S later.
    clock = time.monotonic()
    due: dict[str, int] = {}
    for target in targets:
        key = target.session_public_id
        if clock - cache.touched.get(key, -TOUCH_EVERY_S) >= TOUCH_EVERY_S:
            due[key] = target.session_id
    if not due:
        return
    conn.execute(
        update(_sessions).where(_sessions.c.id.in_(list(due.values()))).values(last_seen_at=now)
    )
    for key in due:
        cache.touched[key] = clock


class PredictionOp:
    """POST /api/predictions as a writer operation: Ack, or RaiseAfterCommit(Conflict) (its
    submission_conflicts row is written and must be kept: server/db/writer.py).
    401/403/422 and the 409 of a closed session are raised (nothing to keep).

    The common case needs one statement, the insert, which itself checks the session (see
    _insert_prediction), and the writer runs those of a whole batch together (`group`). Only the
    first prediction of a maze, or a refused row, takes the full path (`__call__`).
    """

    def __init__(
        self, runtime: StudyRuntime, cache: HotPathCache, token: str, body: PredictionIn
    ) -> None:
        self.runtime = runtime
        self.cache = cache
        self.body = body
        self.payload = body.model_dump(mode="json")
        self.payload["client_id"] = self.client_id = body.client_id.lower()
        self.payload_hash = payload_hash(self.payload)
        self.token_hash = hash_token(token)

    @property
    def natural_key(self) -> str:
        """For a 409 only: not built on the common path."""
        b = self.body
        return f"block={b.block} maze_position={b.maze_position} step={b.step}"

    def ack(self, traj: CachedTrajectory, received_at: str) -> Ack:
        """The acknowledgement, with the move it reveals (and, where the trial has state keys, the
        state it leads to): from the trajectory, so it is the same for the first answer and every
        retry (a stored row's received_at is the stored one)."""
        step = self.body.step
        next_state = traj.states[step + 1] if traj.states is not None else None
        return Ack(
            self.client_id, received_at, traj.actions[step], traj.cells[step + 1], next_state
        )

    def target(self) -> HotTarget | None:
        return self.cache.target(self.token_hash, self.body.block, self.body.maze_position)

    def row(self, target: HotTarget, now: datetime) -> dict[str, Any]:
        """The insert's parameters (step already checked against the trajectory)."""
        body, traj = self.body, target.trajectory
        robot_action = traj.actions[body.step]
        return dict(
            target_session_id=target.session_id,
            token_hash=self.token_hash,
            client_id=self.client_id,
            trajectory_id=traj.id,
            step=body.step,
            previous_step=body.step - 1,
            cell=traj.cells[body.step],
            predicted_action=body.key,
            robot_action=robot_action,
            correct=body.key == robot_action,
            rt_ms=body.rt_ms,
            onset_ts=body.onset_ts,
            key_ts=body.key_ts,
            time_origin=body.time_origin,
            early_presses=body.early_presses,
            payload_hash=self.payload_hash,
            received_at=now,
            state=traj.states[body.step] if traj.states is not None else None,
        )

    @staticmethod
    def group(conn: Connection, ops: list[PredictionOp]) -> list[Ack | None]:
        """The common case of several predictions at once: an Ack for each row stored, None for
        each op the writer must run itself (no cached target, a step out of range, or refused)."""
        hot = _hot_statements(conn)
        now = utcnow()
        ready: list[tuple[int, HotTarget]] = []
        for i, op in enumerate(ops):
            target = op.target()
            if (
                target is not None
                and op.body.step < len(target.trajectory.actions)
                and op.body.key in op.runtime.action_names
            ):
                ready.append((i, target))
        rows = [ops[i].row(target, now) for i, target in ready]
        stored = hot.insert_prediction.inserted_each(dbapi.cursor(conn), rows)
        results: list[Ack | None] = [None] * len(ops)
        received_at = iso(now)
        touched: dict[int, tuple[HotPathCache, list[HotTarget]]] = {}
        for (i, target), ok in zip(ready, stored, strict=True):
            if ok:
                results[i] = ops[i].ack(target.trajectory, received_at)
                touched.setdefault(id(ops[i].cache), (ops[i].cache, []))[1].append(target)
        for cache, targets in touched.values():  # one cache, the app's, outside of tests
            _hot_touch(conn, cache, targets, now)
        return results

    def __call__(self, conn: Connection) -> Ack | RaiseAfterCommit:
        hot = _hot_statements(conn)
        cur = dbapi.cursor(conn)
        body = self.body
        target = self.target()
        if target is None:
            sess = _hot_session(cur, hot, self.runtime, self.token_hash)
            check_writable(sess)
            target = _hot_target(conn, self.cache, sess, self.token_hash, body)
        traj = target.trajectory
        n_steps = len(traj.actions)
        if body.step >= n_steps:
            raise FieldError(
                "step", f"step {body.step} is outside this trajectory (steps 0..{n_steps - 1})"
            )
        if body.key not in self.runtime.action_names:
            keys = ", ".join(sorted(self.runtime.action_names))
            raise FieldError("key", f"{body.key!r} is not a move of this study's robot ({keys})")
        now = utcnow()
        result: Ack | RaiseAfterCommit | None
        if hot.insert_prediction.inserted_each(cur, [self.row(target, now)]) == [True]:
            result = self.ack(traj, iso(now))
        else:
            # Refused: a retry or a conflict (UNIQUE), or the session is closed, withdrawn or no
            # longer this token's. A retry of a stored row still gets its acknowledgement.
            sess = _hot_session(cur, hot, self.runtime, self.token_hash)
            check_writable(sess)
            result = self._existing(conn, sess, traj, now)
            if result is None:
                check_open(sess, "prediction")
                self._check_previous_step(conn, traj)
                raise RuntimeError(f"prediction {self.client_id}: refused, yet no row holds it")
        _hot_touch(conn, self.cache, [target], now)
        return result

    def _existing(
        self, conn: Connection, sess: SessionCheck, traj: CachedTrajectory, now: datetime
    ) -> Ack | RaiseAfterCommit | None:
        p = _predictions.c
        columns = (p.client_id, p.session_id, p.payload_hash, p.received_at)
        verdict = stored_verdict(
            by_client_id=lambda: conn.execute(
                select(*columns).where(p.client_id == self.client_id)
            ).first(),
            by_natural_key=lambda: conn.execute(
                select(*columns).where(p.trajectory_id == traj.id, p.step == self.body.step)
            ).first(),
            client_id=self.client_id,
            session_id=sess.id,
            submitted_hash=self.payload_hash,
            stored_hash=lambda row: row.payload_hash,
            natural_key=self.natural_key,
        )
        if isinstance(verdict, str):
            return self._conflict(conn, sess, verdict, now)
        return None if verdict is None else self.ack(traj, verdict.received_at)

    def _check_previous_step(self, conn: Connection, traj: CachedTrajectory) -> None:
        """The 409 of a step sent before the one it follows is stored (the insert's order rule)."""
        step = self.body.step
        if step == 0:
            return
        p = _predictions.c
        found = conn.execute(
            select(p.id).where(p.trajectory_id == traj.id, p.step == step - 1)
        ).first()
        if found is None:
            raise Conflict(f"step {step} is asked only once step {step - 1} is stored")

    def _conflict(
        self, conn: Connection, sess: SessionCheck, message: str, now: datetime
    ) -> RaiseAfterCommit:
        conn.execute(
            insert(_conflicts).values(
                session_id=sess.id,
                endpoint="predictions",
                natural_key=self.natural_key,
                client_id=self.client_id,
                payload=json.dumps(self.payload, sort_keys=True),
                received_at=now,
            )
        )
        log.warning(
            "409 predictions %s (session %s): %s", self.natural_key, sess.public_id, message
        )
        return RaiseAfterCommit(Conflict(message))

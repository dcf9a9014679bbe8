"""The group-commit writer (server/db/writer.py) with the prediction operation
(server/participant/predictions.py):
savepoints isolate a failing operation, duplicates collapse, a failed commit acknowledges
nothing."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from sqlalchemy import event, func, select, update

from server.clock import as_utc
from server.db.models import ParticipantSession, Prediction, SubmissionConflict
from server.db.writer import CommitFailed, Writer
from server.errors import Conflict, FieldError
from server.participant import predictions
from server.participant.idempotency import Ack
from server.participant.routes import COOKIE_NAME
from server.participant.schemas import PredictionIn
from tests.participant.conftest import Harness, new_id, prediction


def count(h: Harness, model: Any) -> int:
    with h.db() as db:
        return int(db.scalar(select(func.count()).select_from(model)))


@pytest.fixture
def writer(harness: Harness) -> Iterator[Writer]:
    """A second writer on the app's database; its long linger puts everything submitted at once
    into one batch."""
    w = Writer(harness.app.state.services.engine, linger_s=0.5)
    w.start()
    yield w
    w.stop()


def participant(h: Harness) -> tuple[Any, str, list[dict[str, Any]]]:
    c = h.participant()
    assert c.post("/api/consent", json={}).status_code == 200
    return c, c.cookies[COOKIE_NAME], c.get("/api/session").json()["trials"]


def submit_all(
    h: Harness, w: Writer, token: str, bodies: list[dict[str, Any]], *, warm: bool = False
) -> list[Any]:
    """Submit every body at once; results or exceptions, in order. warm: with the app's cache,
    which GET /api/session filled, so the batch's common case goes through PredictionOp.group;
    else a cold one, so each operation takes the full path."""
    cache = h.app.state.services.hot_cache if warm else predictions.HotPathCache()

    async def go() -> list[Any]:
        ops = [
            predictions.PredictionOp(h.runtime, cache, token, PredictionIn.model_validate(b))
            for b in bodies
        ]
        return await asyncio.gather(*(w.submit(op) for op in ops), return_exceptions=True)

    return asyncio.run(go())


@pytest.fixture
def grouped(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """How many operations PredictionOp.group answered, call by call."""
    answered: list[int] = []
    original = predictions.PredictionOp.group

    def counting(conn: Any, ops: list[Any]) -> list[Any]:
        results = original(conn, ops)
        answered.append(sum(r is not None for r in results))
        return results

    monkeypatch.setattr(predictions.PredictionOp, "group", staticmethod(counting))
    return answered


def count_commits(h: Harness) -> list[int]:
    commits = [0]

    @event.listens_for(h.app.state.services.engine, "commit")
    def _count(_conn: Any) -> None:
        commits[0] += 1

    return commits


@pytest.mark.parametrize("warm", [False, True], ids=["full-path", "grouped"])
def test_one_failing_operation_leaves_the_rest_of_its_batch(
    harness: Harness, writer: Writer, grouped: list[int], warm: bool
) -> None:
    _c, token, trials = participant(harness)
    trial = trials[1]
    first = prediction(trial, 0)
    bodies = [
        first,
        prediction(trial, 1),
        {**first, "client_id": new_id()},  # same (trajectory, step): 409, kept
        prediction(trial, trial["steps"], key="up"),  # outside the trajectory: 422
        prediction(trial, 2),
    ]
    commits = count_commits(harness)
    results = submit_all(harness, writer, token, bodies, warm=warm)
    assert commits == [1]  # one batch, one transaction
    # grouped: the three new rows went in together; the batch was then redone op by op, because
    # the 422 raised, and the group is not used in that second pass
    assert grouped == ([3] if warm else [0])
    assert [type(r) for r in results] == [
        Ack,
        Ack,
        Conflict,
        FieldError,
        Ack,
    ]
    assert [r.client_id for r in results if isinstance(r, Ack)] == [
        bodies[i]["client_id"] for i in (0, 1, 4)
    ]
    assert count(harness, Prediction) == 3
    with harness.db() as db:
        conflict = db.scalars(select(SubmissionConflict)).one()
    assert conflict.client_id == bodies[2]["client_id"]
    assert conflict.natural_key == "block=1 maze_position=0 step=0"


def test_an_operation_that_raises_is_rolled_back_alone(harness: Harness, writer: Writer) -> None:
    _c, token, trials = participant(harness)
    cache = predictions.HotPathCache()
    good = predictions.PredictionOp(
        harness.runtime, cache, token, PredictionIn(**prediction(trials[1], 0))
    )
    half = predictions.PredictionOp(
        harness.runtime, cache, token, PredictionIn(**prediction(trials[1], 1))
    )

    def half_then_fail(conn: Any) -> Any:
        half(conn)  # its row is written, then the operation fails: the savepoint takes it back
        raise RuntimeError("boom")

    async def go() -> list[Any]:
        return await asyncio.gather(
            writer.submit(good), writer.submit(half_then_fail), return_exceptions=True
        )

    ok, failed = asyncio.run(go())
    assert isinstance(ok, Ack) and isinstance(failed, RuntimeError)
    with harness.db() as db:
        assert list(db.scalars(select(Prediction.step))) == [0]


@pytest.mark.parametrize("warm", [False, True], ids=["full-path", "grouped"])
def test_concurrent_duplicates_store_one_row_and_identical_acks(
    harness: Harness, writer: Writer, grouped: list[int], warm: bool
) -> None:
    c, token, trials = participant(harness)
    # Steps in order (the insert stores step k only after step k-1): the copies come first.
    body = prediction(trials[1], 0)
    others = [prediction(trials[1], step) for step in (1, 2)]
    results = submit_all(harness, writer, token, [body] * 12 + others, warm=warm)[:12]
    # grouped: the first copy and the two others stored together, the 11 other copies refused
    # there and answered by the full path
    assert grouped == ([3] if warm else [0])
    assert all(isinstance(r, Ack) for r in results)
    assert len(set(results)) == 1
    assert count(harness, Prediction) == 3
    # a later retry over HTTP (the app's own writer) answers byte for byte the same
    r = c.post("/api/predictions", json=body)
    assert r.status_code == 200 and r.json() == results[0].as_dict()
    assert count(harness, Prediction) == 3 and count(harness, SubmissionConflict) == 0


def test_failed_commit_acknowledges_nothing_and_a_retry_stores_once(
    harness: Harness, writer: Writer
) -> None:
    c, token, trials = participant(harness)
    bodies = [prediction(trials[1], step) for step in range(3)]
    engine = harness.app.state.services.engine

    def fail(_conn: Any) -> None:
        raise OSError("injected: disk full")

    event.listen(engine, "commit", fail)
    try:
        results = submit_all(harness, writer, token, bodies)
        assert all(isinstance(r, CommitFailed) for r in results), results
        # the HTTP answer is a 503 (the client's outbox retries it)
        r = c.post("/api/predictions", json=bodies[0])
        assert r.status_code == 503
    finally:
        event.remove(engine, "commit", fail)
    assert count(harness, Prediction) == 0
    # the writers reconnect; the retries (same client ids) store each row once
    retried = submit_all(harness, writer, token, bodies)
    assert [r.client_id for r in retried] == [b["client_id"] for b in bodies]
    assert c.post("/api/predictions", json=bodies[0]).json() == retried[0].as_dict()
    assert count(harness, Prediction) == 3


@pytest.mark.parametrize("warm", [False, True], ids=["full-path", "grouped"])
def test_predictions_keep_last_seen_at_fresh(
    harness: Harness, writer: Writer, grouped: list[int], warm: bool
) -> None:
    """last_seen_at feeds "abandoned": a stored prediction refreshes it (at most every 10 s)."""
    _c, token, trials = participant(harness)
    long_ago = datetime(2020, 1, 1, tzinfo=UTC)
    with harness.db() as db:
        db.execute(update(ParticipantSession).values(last_seen_at=long_ago))
        db.commit()
    harness.app.state.services.hot_cache.touched.clear()
    before = datetime.now(UTC)
    bodies = [prediction(trials[1], step) for step in range(3)]
    results = submit_all(harness, writer, token, bodies, warm=warm)
    assert all(isinstance(r, Ack) for r in results)
    assert grouped == ([3] if warm else [0])
    with harness.db() as db:
        seen = as_utc(db.scalars(select(ParticipantSession.last_seen_at)).one())
    assert seen is not None and seen >= before - timedelta(seconds=1)

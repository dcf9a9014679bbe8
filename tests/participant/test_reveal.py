"""The reveal contract (docs/api.md "Reveal"), on SQLite and PostgreSQL: the robot's moves reach
the participant one at a time, in the acknowledgement of each stored prediction, and nothing the
participant can read (the entry page, the state, every acknowledgement, error bodies, cookies)
holds a move that was not predicted yet."""

from __future__ import annotations

import json
from typing import Any

import pytest
from sqlalchemy import select

from server.db.models import ParticipantSession, Prediction, Trial
from tests.participant.conftest import Harness, config_text, final_body, new_id, prediction
from tests.study.texts import FIREFIGHTER, ORIENTED, example

ACK_KEYS = ["client_id", "received_at", "robot_action", "next_cell"]
STATE_ACK_KEYS = [*ACK_KEYS, "next_state"]  # a trial with states: firefighter, oriented


def stored_trials(h: Harness) -> dict[tuple[int, int], Trial]:
    with h.db() as db:
        sess = db.scalars(select(ParticipantSession)).one()
        return {(t.block, t.maze_position): t for t in sess.trials}


TRIAL_KEYS = {
    "phase", "block", "maze_position", "maze", "robot_color", "layout", "kind", "steps", "cells",
    "states", "actions", "answered",
}  # fmt: skip
STATE_KEYS = {
    "session_id", "status", "consented", "pilot", "protocol", "trials", "questionnaires_done",
    "final_done", "completion_code", "redirect_url", "progress",
}  # fmt: skip


def all_keys(value: Any) -> set[str]:
    if isinstance(value, dict):
        return set(value) | {k for v in value.values() for k in all_keys(v)}
    if isinstance(value, list):
        return {k for v in value for k in all_keys(v)}
    return set()


def assert_nothing_ahead(text: str, state: dict[str, Any], truth: dict[tuple[int, int], Trial]):
    """Each trial of `state` shows exactly cells[0..k], states[0..k] (where it has states) and
    actions[0..k-1] (k = first unanswered step), and nothing else in the response can hold a
    trajectory (no other field at all)."""
    assert set(state) == STATE_KEYS
    rest = {k: v for k, v in state.items() if k != "trials"}
    assert not all_keys(rest) & {"cells", "states", "actions", "trajectory", "trials", "path"}
    assert json.loads(text) == state
    assert len(state["trials"]) == len(truth)
    for t in state["trials"]:
        assert set(t) == TRIAL_KEYS
        full = truth[(t["block"], t["maze_position"])]
        done = set(t["answered"])
        k = 0
        while k < len(full.actions) and k in done:
            k += 1
        assert t["cells"] == list(full.cells[: k + 1]), (t["block"], t["maze_position"], k)
        assert t["actions"] == list(full.actions[:k])
        assert t["states"] == (None if full.states is None else list(full.states[: k + 1]))
        assert t["steps"] == len(full.actions)


def test_every_participant_read_reveals_only_what_was_predicted(harness: Harness) -> None:
    c = harness.client()
    entry = c.get("/", params={"participant": "walker"})
    assert entry.status_code == 200
    before = c.get("/api/session")
    assert before.json()["trials"] == [] and "cells" not in before.text
    assert c.post("/api/consent", json={}).status_code == 200
    truth = stored_trials(harness)
    # The entry page, fetched again with the session cookie, is the plain shell: no trajectory.
    page = c.get("/", params={"participant": "walker"}).text
    for t in truth.values():
        assert json.dumps(list(t.cells)) not in page and json.dumps(list(t.actions)) not in page
    for cookie in c.cookies.jar:
        assert "cells" not in (cookie.value or "") and "right" not in (cookie.value or "")
    for (block, position), full in sorted(truth.items()):
        for step in range(len(full.actions)):
            r = c.get("/api/session")
            state = r.json()
            assert_nothing_ahead(r.text, state, truth)
            trial = next(
                t for t in state["trials"] if (t["block"], t["maze_position"]) == (block, position)
            )
            # The step asked: its cell is the last one shown.
            assert trial["cells"][-1] == full.cells[step]
            # A prediction sent ahead of its turn is refused and reveals nothing.
            if step + 1 < len(full.actions):
                ahead = c.post("/api/predictions", json=prediction(trial, step + 1, key="up"))
                assert ahead.status_code == 409
                for cell in full.cells[step + 1 :]:
                    assert f'"{cell}"' not in ahead.text
            ack = c.post("/api/predictions", json=prediction(trial, step, key="up"))
            assert ack.status_code == 200, ack.text
            body = ack.json()
            assert list(body) == ACK_KEYS
            assert body["robot_action"] == full.actions[step]
            assert body["next_cell"] == full.cells[step + 1]
    final = c.get("/api/session")
    assert_nothing_ahead(final.text, final.json(), truth)  # every trial now shows all of it
    # The other acknowledgements carry no move.
    colors = final.json()["protocol"]["robot_colors"]
    event = c.post("/api/events", json={"client_id": new_id(), "kind": "blur"})
    q = c.post(
        "/api/questionnaire",
        json={"client_id": new_id(), "block": 1, "anticipation": 4, "logic": 4, "surprise": 4},
    )
    f = c.post("/api/final", json=final_body(colors))
    for r in (event, q, f):
        assert r.status_code == 200 and list(r.json()) == ["client_id", "received_at"]


def test_the_ack_is_the_same_bytes_on_every_retry_and_after_a_restart(
    make_harness: Any,
) -> None:
    h = make_harness()
    c = h.participant("retrier")
    assert c.post("/api/consent", json={}).status_code == 200
    trial = c.get("/api/session").json()["trials"][1]
    body = prediction(trial, 0, key="left")
    first = c.post("/api/predictions", json=body)
    assert first.status_code == 200 and list(first.json()) == ACK_KEYS
    # A retry on the full path (the cache emptied) and on the hot path: the same bytes.
    h.app.state.services.hot_cache.targets.clear()
    assert c.post("/api/predictions", json=body).content == first.content
    assert c.post("/api/predictions", json=body).content == first.content
    # A restart: a new app on the same database and config, the same cookie.
    again = make_harness()
    other = again.client()
    other.cookies.update({"pl_session": c.cookies["pl_session"]})
    assert other.post("/api/predictions", json=body).content == first.content
    with again.db() as db:
        assert len(list(db.scalars(select(Prediction)))) == 1


def test_upfront_keeps_the_whole_trajectory_in_the_state(make_harness: Any) -> None:
    h = make_harness(config_text(reveal='"upfront"'))
    c = h.participant()
    assert c.post("/api/consent", json={}).status_code == 200
    state = c.get("/api/session").json()
    assert state["protocol"]["reveal"] == "upfront"
    truth = stored_trials(h)
    for t in state["trials"]:
        full = truth[(t["block"], t["maze_position"])]
        assert t["cells"] == list(full.cells) and t["actions"] == list(full.actions)
    ack = c.post("/api/predictions", json=prediction(state["trials"][0], 0))
    assert list(ack.json()) == ACK_KEYS  # the acknowledgement has the same shape in both modes


def _task_config(task: str, **study: str) -> str:
    """The example study of a task with states; a firefighter trajectory cut to 6 moves."""
    if task == "firefighter":
        return example(FIREFIGHTER, firefighter_moves="6", **study)
    return example(ORIENTED, **study)


@pytest.mark.parametrize("task", ["firefighter", "oriented"])
def test_a_task_with_states_reveals_them_one_at_a_time(make_harness: Any, task: str) -> None:
    """The tank state and the heading tell a move as a cell does (an oriented turn changes the
    heading only): GET /api/session shows states[0..k], and each acknowledgement brings the next
    one as "next_state", after the maze's four keys."""
    h = make_harness(_task_config(task))
    c = h.participant(f"{task}-walker")
    assert c.post("/api/consent", json={}).status_code == 200
    truth = stored_trials(h)
    assert all(t.states is not None for t in truth.values())
    # The practice and the first test trial step by step, with a read before each step; then
    # the rest with a read at each trial's start.
    for n, ((block, position), full) in enumerate(sorted(truth.items())):
        assert full.states is not None
        for step in range(len(full.actions)):
            if n < 2 or step == 0:
                r = c.get("/api/session")
                state = r.json()
                assert_nothing_ahead(r.text, state, truth)
                trial = next(
                    t
                    for t in state["trials"]
                    if (t["block"], t["maze_position"]) == (block, position)
                )
                assert trial["kind"] == task
                assert trial["states"][-1] == full.states[step]
            if n < 2 and step + 1 < len(full.actions):
                ahead = c.post("/api/predictions", json=prediction(trial, step + 1))
                assert ahead.status_code == 409
                for later in full.states[step + 1 :]:
                    assert later not in ahead.text
            ack = c.post("/api/predictions", json=prediction(trial, step))
            assert ack.status_code == 200, ack.text
            body = ack.json()
            assert list(body) == STATE_ACK_KEYS
            assert body["robot_action"] == full.actions[step]
            assert body["next_cell"] == full.cells[step + 1]
            assert body["next_state"] == full.states[step + 1]
    final = c.get("/api/session")
    assert_nothing_ahead(final.text, final.json(), truth)


@pytest.mark.parametrize("task", ["firefighter", "oriented"])
def test_a_state_ack_is_the_same_bytes_on_every_retry_and_after_a_restart(
    make_harness: Any, task: str
) -> None:
    text = _task_config(task)
    h = make_harness(text)
    c = h.participant(f"{task}-retrier")
    assert c.post("/api/consent", json={}).status_code == 200
    trial = c.get("/api/session").json()["trials"][1]
    body = prediction(trial, 0)
    first = c.post("/api/predictions", json=body)
    assert first.status_code == 200 and list(first.json()) == STATE_ACK_KEYS
    h.app.state.services.hot_cache.targets.clear()  # the full path
    assert c.post("/api/predictions", json=body).content == first.content
    assert c.post("/api/predictions", json=body).content == first.content  # the hot path
    again = make_harness(text)
    other = again.client()
    other.cookies.update({"pl_session": c.cookies["pl_session"]})
    assert other.post("/api/predictions", json=body).content == first.content
    with again.db() as db:
        assert len(list(db.scalars(select(Prediction)))) == 1


@pytest.mark.parametrize("task", ["firefighter", "oriented"])
def test_upfront_keeps_the_whole_states_in_the_state(make_harness: Any, task: str) -> None:
    h = make_harness(_task_config(task, reveal='"upfront"'))
    c = h.participant()
    assert c.post("/api/consent", json={}).status_code == 200
    state = c.get("/api/session").json()
    truth = stored_trials(h)
    for t in state["trials"]:
        full = truth[(t["block"], t["maze_position"])]
        assert t["states"] == list(full.states or []) and t["cells"] == list(full.cells)
        assert t["actions"] == list(full.actions)
    ack = c.post("/api/predictions", json=prediction(state["trials"][0], 0))
    assert list(ack.json()) == STATE_ACK_KEYS  # the same shape in both modes

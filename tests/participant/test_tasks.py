"""The firefighter and oriented tasks through the participant API: the trial's kind and states,
the keys each task takes, the state stored with each prediction; a study's own questionnaire
items; a whole simulated study of each task."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import httpx
import numpy as np
from sqlalchemy import select

from server import simulate
from server.db.models import Prediction, QuestionnaireResponse, Trial
from server.study.config import load_config
from solver import ORIENTED_ACTIONS, solve_policy
from tests.participant.conftest import Harness, new_id, prediction, run_whole_study
from tests.study.texts import FIREFIGHTER, ORIENTED, example, short

CUSTOM_ITEMS = """items = [
  { name = "predictable", text = "I could tell what it would do." },
  { name = "smooth", text = "It moved smoothly." },
]"""


def _with_items(text: str) -> str:
    head, _, rest = text.partition("items = [")
    _, _, tail = rest.partition("]\n")
    return head + CUSTOM_ITEMS + "\n" + tail


def _first_test_trial(state: dict[str, Any]) -> dict[str, Any]:
    return next(t for t in state["trials"] if t["phase"] == "test")


def _walk(c: Any, trial: dict[str, Any], key: str) -> tuple[list[str], list[str], list[str]]:
    """Predict every step of `trial` with `key`; the whole trajectory as the acknowledgements
    revealed it, one move at a time (docs/api.md "Reveal"): (cells, states, actions)."""
    cells, states, actions = list(trial["cells"]), list(trial["states"]), list(trial["actions"])
    assert len(cells) == len(states) == 1 and actions == []  # nothing ahead of step 0
    for step in range(trial["steps"]):
        r = c.post("/api/predictions", json=prediction(trial, step, key=key))
        assert r.status_code == 200, r.text
        ack = r.json()
        assert list(ack) == ["client_id", "received_at", "robot_action", "next_cell", "next_state"]
        actions.append(ack["robot_action"])
        cells.append(ack["next_cell"])
        states.append(ack["next_state"])
    return cells, states, actions


def test_oriented_trials_carry_headings_and_take_three_keys(
    make_harness: Callable[..., Harness],
) -> None:
    harness = make_harness(example(ORIENTED, move_delay_ms="0"))
    c = harness.participant("o-1")
    assert c.post("/api/consent", json={}).status_code == 200
    state = c.get("/api/session").json()
    trial = _first_test_trial(state)
    assert trial["kind"] == "oriented"
    assert trial["states"] == [f"{trial['cells'][0]}:N"]  # the robot starts facing North
    # the maze's arrow names are not moves of this robot: 422 naming the key, nothing stored
    r = c.post("/api/predictions", json=prediction(trial, 0, key="up"))
    assert r.status_code == 422 and r.json()["message"].startswith("key:"), r.text
    cells, states, actions = _walk(c, trial, "turn_right")
    assert len(states) == len(cells) == len(actions) + 1 == trial["steps"] + 1
    assert set(actions) <= set(ORIENTED_ACTIONS)
    assert all(s.split(":")[0] == cell for s, cell in zip(states, cells, strict=True))
    # once answered, the state holds the whole trajectory, as the acknowledgements told it
    shown = next(
        t
        for t in c.get("/api/session").json()["trials"]
        if (t["block"], t["maze_position"]) == (trial["block"], trial["maze_position"])
    )
    assert (shown["cells"], shown["states"], shown["actions"]) == (cells, states, actions)
    with harness.db() as db:
        rows = db.scalars(
            select(Prediction).join(Trial, Trial.id == Prediction.trajectory_id)
            .where(Trial.block == trial["block"], Trial.maze_position == trial["maze_position"])
            .order_by(Prediction.step)
        ).all()  # fmt: skip
        assert [r.state for r in rows] == states[:-1]
        assert {r.predicted_action for r in rows} == {"turn_right"}
        assert [r.robot_action for r in rows] == actions
        assert [r.correct for r in rows] == [a == "turn_right" for a in actions]


def test_firefighter_trials_carry_the_tank_and_last_the_configured_moves(
    make_harness: Callable[..., Harness],
) -> None:
    harness = make_harness(example(FIREFIGHTER, firefighter_moves="12"))
    c = harness.participant("f-1")
    state = c.get("/api/session").json()
    assert state["trials"] == []  # no session before consent
    assert c.post("/api/consent", json={}).status_code == 200
    state = c.get("/api/session").json()
    tests = [t for t in state["trials"] if t["phase"] == "test"]
    assert {t["kind"] for t in tests} == {"firefighter"} and len(tests) == 9
    assert all(t["steps"] == 12 for t in tests)  # no goal: exactly firefighter_moves
    practice = state["trials"][0]
    assert practice["phase"] == "practice" and practice["steps"] == 30
    for t in tests:
        assert t["states"] == [f"{t['cells'][0]}:empty"]  # the tank starts empty
    r = c.post("/api/predictions", json=prediction(tests[0], 0, key="forward"))
    assert r.status_code == 422, r.text  # an oriented key on a firefighter grid
    _cells, states, actions = _walk(c, tests[0], "up")
    assert len(actions) == 12 and {s.split(":")[1] for s in states} <= {"empty", "full"}
    done = run_whole_study(c)
    assert done["progress"]["answered"] == done["progress"]["total"]
    for t in done["trials"]:  # every trial answered: all of it shown
        assert len(t["actions"]) == t["steps"] and len(t["states"]) == t["steps"] + 1
    with harness.db() as db:
        states = db.scalars(select(Prediction.state).where(Prediction.state.is_not(None))).all()
        assert len(states) == done["progress"]["total"]
        assert {s.split(":")[1] for s in states} == {"empty", "full"}


def test_a_maze_prediction_has_no_state(harness: Harness) -> None:
    c = harness.participant()
    state = run_whole_study(c)
    assert {t["kind"] for t in state["trials"]} == {"maze"}
    assert all(t["states"] is None for t in state["trials"])
    with harness.db() as db:
        assert set(db.scalars(select(Prediction.state))) == {None}
        rows = db.scalars(select(QuestionnaireResponse)).all()
        assert {(r.anticipation, r.logic, r.surprise) for r in rows} == {(5, 6, 2)}
        assert all(r.answers == {"anticipation": 5, "logic": 6, "surprise": 2} for r in rows)


def test_the_studys_own_questionnaire_items(make_harness: Callable[..., Harness]) -> None:
    harness = make_harness(_with_items(short(["mdp_s", "pred_action"])))
    c = harness.participant("q-1")
    assert c.post("/api/consent", json={}).status_code == 200
    state = c.get("/api/session").json()
    assert [i["name"] for i in state["protocol"]["items"]] == ["predictable", "smooth"]
    body = {"client_id": new_id(), "block": 1, "predictable": 6, "smooth": 3}
    # the paper's items are no fields of this study's questionnaire, and every item is needed
    for wrong in (
        {**body, "anticipation": 5},
        {k: v for k, v in body.items() if k != "smooth"},
        {**body, "smooth": 8},
        {**body, "smooth": True},
    ):
        r = c.post("/api/questionnaire", json=wrong)
        assert r.status_code == 422, (wrong, r.text)
    first = c.post("/api/questionnaire", json=body)
    assert first.status_code == 200, first.text
    assert c.post("/api/questionnaire", json=body).json() == first.json()  # a retry: same ack
    again = {**body, "client_id": new_id(), "smooth": 4}
    assert c.post("/api/questionnaire", json=again).status_code == 409
    with harness.db() as db:
        rows = db.scalars(select(QuestionnaireResponse)).all()
        assert len(rows) == 1
        assert rows[0].answers == {"predictable": 6, "smooth": 3}
        assert (rows[0].anticipation, rows[0].logic, rows[0].surprise) == (None, None, None)


def test_simulated_participants_run_every_task(make_harness: Callable[..., Harness]) -> None:
    """The simulator drives the firefighter and the oriented studies end to end, with the
    paper's observer and with a softmax observer."""
    for path, extra in ((FIREFIGHTER, {"firefighter_moves": "10"}), (ORIENTED, {})):
        harness = make_harness(example(path, **extra))
        for observer, tau in (("model", 0.1), ("softmax", 0.05)):
            report = simulate.run(
                "http://testserver",
                3,
                observer=observer,
                tau=tau,
                seed=5,
                id_prefix=f"sim-{observer}",
                transport_factory=lambda h=harness: httpx.ASGITransport(app=h.app),
            )
            assert report.completed == 3, [p.error for p in report.participants][:3]
            assert all(p.predictions > 0 for p in report.participants)


def test_observers_read_the_robots_state() -> None:
    """Each observer predicts from the robot's state (tank, heading), not its cell only: a cold
    softmax observer picks among mdp_s's argmax at the state, as the model observer does, and
    the oriented robot gets the oriented keys."""
    for path in (FIREFIGHTER, ORIENTED):
        loaded = load_config(path)
        grid = loaded.grids[loaded.config.study.test_mazes[0]]
        sol = solve_policy(grid, "mdp_s", **loaded.solve_options)
        traj = sol.sample(np.random.default_rng(2), max_moves=40)
        trial = {
            "kind": grid.kind,
            "layout": list(grid.rows),
            "cells": traj.cells,
            "states": traj.states,
            "actions": traj.actions,
        }
        rng = np.random.default_rng(3)
        cold = simulate.Observer("softmax", rng, tau=1e-4)
        model = simulate.Observer("model", rng)
        random_keys = simulate.Observer("random", rng)
        for state in traj.states[:-1]:
            assert cold.predict(trial, state) in sol.observer_psi[state], (path.name, state)
            assert model.predict(trial, state) in sol.observer_psi[state]
            assert random_keys.predict(trial, state) in sol.actions

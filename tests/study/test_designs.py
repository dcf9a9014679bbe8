"""Each design's balance over 60 simulated participants, run in-process through the participant
API (server.simulate over an ASGI transport): within (orders), between (conditions), mixed
(groups, then orders), and the maze orders (a balanced Latin square, fixed, shuffle)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from itertools import pairwise
from typing import Any

import httpx
import pytest
from sqlalchemy import select

from server import simulate
from server.db.models import (
    Assignment,
    FinalQuestionnaire,
    Participant,
    ParticipantSession,
    QuestionnaireResponse,
    Trial,
)
from server.study.design import williams_rows
from tests.participant.conftest import Harness
from tests.study.texts import seven, short

N = 60


def _simulate(harness: Harness, n: int = N, **kw: Any) -> simulate.SimulationReport:
    report = simulate.run(
        "http://testserver",
        n,
        observer="model",
        seed=3,
        concurrency=8,
        timeout_s=600,
        transport_factory=lambda: httpx.ASGITransport(app=harness.app),
        **kw,
    )
    assert report.completed == n, [p.error for p in report.participants if not p.ok][:3]
    return report


def _consent(harness: Harness, pid: str) -> None:
    """A participant who enters and consents: a session (and its assignment) exists from consent
    on (docs/api.md "Identity"), so an entry alone draws nothing."""
    r = harness.participant(pid).post("/api/consent", json={})
    assert r.status_code == 200, r.text


def _assignments(harness: Harness) -> list[Assignment]:
    """The assignments of this harness's study (apps of one test share its database)."""
    with harness.db() as db:
        return list(
            db.scalars(
                select(Assignment)
                .join(ParticipantSession, ParticipantSession.id == Assignment.session_id)
                .join(Participant, Participant.id == ParticipantSession.participant_id)
                .where(Participant.study_id == harness.runtime.study_id)
                .order_by(Assignment.session_id)
            )
        )


def test_within_orders_are_balanced(make_harness: Callable[..., Harness]) -> None:
    names = ["mdp_s", "soft", "pred_action"]
    soft = '[conditions.soft]\npolicy = "pred_action"\nsoftmax_tau = 0.5\n'
    harness = make_harness(short(names, soft))
    _simulate(harness)
    rows = _assignments(harness)
    orders = Counter(tuple(a.policy_order) for a in rows)
    assert len(orders) == 6 and set(orders.values()) == {10}, orders  # 60 / 6 permutations
    assert all(sorted(a.policy_order) == sorted(names) for a in rows)
    assert all(len(set(a.robot_colors)) == 3 for a in rows)  # three robots, one per block


def test_within_a_given_latin_square_of_orders(make_harness: Callable[..., Harness]) -> None:
    square = '[["mdp_s", "mdp_b", "pred_action"], ["mdp_b", "pred_action", "mdp_s"],'
    square += ' ["pred_action", "mdp_s", "mdp_b"]]'
    harness = make_harness(short(["mdp_s", "mdp_b", "pred_action"], policy_orders=square))
    for i in range(N):
        _consent(harness, f"w-{i}")
    orders = Counter(tuple(a.policy_order) for a in _assignments(harness))
    assert set(orders.values()) == {20} and len(orders) == 3, orders


def test_between_conditions_are_balanced(make_harness: Callable[..., Harness]) -> None:
    mixed = '[conditions.mixed]\npolicy = "pred_action"\nmix_lambda = 0.5\n'
    harness = make_harness(
        short(["mdp_s", "mdp_b", "mixed"], mixed, design='"between"', blocks="2")
    )
    _simulate(harness)
    rows = _assignments(harness)
    per_condition = Counter(a.policy_order[0] for a in rows)
    assert per_condition == {"mdp_s": 20, "mdp_b": 20, "mixed": 20}, per_condition
    for a in rows:  # one condition in every block, shown by one robot
        assert len(a.policy_order) == 2 and len(set(a.policy_order)) == 1
        assert len(a.robot_colors) == 2 and len(set(a.robot_colors)) == 1
    with harness.db() as db:
        # every block has its questionnaire; the one-robot rankings are that robot
        assert db.query(QuestionnaireResponse).count() == 2 * N
        finals = list(db.scalars(select(FinalQuestionnaire)))
        assert len(finals) == N and all(len(f.rank_anticipation) == 1 for f in finals)
        trials = list(db.scalars(select(Trial).where(Trial.phase == "test")))
        assert {t.bias_order for t in trials if t.policy == "mdp_b"} <= {
            "urdl", "rudl", "drul", "lurd"
        }  # fmt: skip
        assert all(t.bias_order is None for t in trials if t.policy != "mdp_b")


def test_mixed_groups_then_orders_are_balanced(make_harness: Callable[..., Harness]) -> None:
    groups = (
        '[["mdp_s", "pred_action"], ["mdp_b", "pred_action"], ["mdp_s", "mdp_b", "pred_action"]]'
    )
    harness = make_harness(
        short(["mdp_s", "mdp_b", "pred_action"], design='"mixed"', groups=groups)
    )
    _simulate(harness)
    rows = _assignments(harness)
    by_group = Counter(frozenset(a.policy_order) for a in rows)
    # groups first: 20 each, although the third has 6 orders and the others 2
    assert sorted(by_group.values()) == [20, 20, 20], by_group
    orders = Counter(tuple(a.policy_order) for a in rows)
    for group in by_group:
        counts = [n for o, n in orders.items() if frozenset(o) == group]
        assert max(counts) - min(counts) <= 1 and sum(counts) == 20, (group, counts)
    assert all(len(set(a.robot_colors)) == len(a.policy_order) for a in rows)


@pytest.mark.parametrize("design", ["between", "within"])
def test_latin_maze_orders_are_balanced(make_harness: Callable[..., Harness], design: str) -> None:
    """Seven mazes, M6 fixed 4th: the six others follow a balanced Latin square (6 rows), so
    that over each arm's sessions every condition meets every maze at every position equally
    often, and each maze right after each other one equally often."""
    names = ["mdp_s", "pred_action"]
    harness = make_harness(seven(names, maze_order='"latin"', design=f'"{design}"'))
    for i in range(N):
        _consent(harness, f"l-{i}")
    rows = _assignments(harness)
    free = ["M1", "M2", "M3", "M4", "M5", "M7"]  # test_mazes order without the fixed M6
    square = [[free[i] for i in row] for row in williams_rows(6)]
    position: dict[str, Counter[tuple[str, int]]] = {c: Counter() for c in names}
    neighbours: dict[str, Counter[tuple[str, str]]] = {c: Counter() for c in names}
    for a in rows:
        assert a.latin_row is not None
        for block, (condition, order) in enumerate(zip(a.policy_order, a.maze_orders, strict=True)):
            assert order[3] == "M6"
            rest = order[:3] + order[4:]
            assert rest == square[(a.latin_row + block) % 6]
            position[condition].update((m, p) for p, m in enumerate(rest))
            neighbours[condition].update(pairwise(rest))
    sessions = N // 2 if design == "between" else N  # sessions that meet each condition
    for condition in names:
        assert set(position[condition].values()) == {sessions // 6}, position[condition]
        assert len(neighbours[condition]) == 30  # 6 x 5 ordered pairs, each equally often
        assert set(neighbours[condition].values()) == {sessions * 5 // 30}
    rows_used = Counter((a.order_index, a.latin_row) for a in rows)
    assert max(rows_used.values()) - min(rows_used.values()) <= 1


def test_fixed_and_shuffled_maze_orders(make_harness: Callable[..., Harness]) -> None:
    fixed = make_harness(seven(["mdp_s"], maze_order='"fixed"', fixed_positions="{}"))
    for i in range(5):
        _consent(fixed, f"f-{i}")
    for a in _assignments(fixed):
        assert a.maze_orders == [[f"M{i}" for i in range(1, 8)]] and a.latin_row is None
    shuffled = make_harness(seven(["mdp_s", "pred_action"], id='"seven-shuffle"'))
    for i in range(30):
        _consent(shuffled, f"s-{i}")
    orders = [a.maze_orders for a in _assignments(shuffled)]
    assert all(block[3] == "M6" for o in orders for block in o)
    assert len(Counter(o[0][0] for o in orders)) > 2  # shuffled: several first mazes

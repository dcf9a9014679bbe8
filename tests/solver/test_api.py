"""The public API the server calls: names, shapes, units and the options beyond the paper."""

from __future__ import annotations

import numpy as np
import pytest

import solver
from solver import ACTIONS, PolicySolution, solve_policy

from ._paper import grid


def test_public_names():
    for name in (
        "ACTIONS",
        "Grid",
        "parse_grid",
        "LayoutError",
        "NotConvergedError",
        "IllDefinedProblemError",
        "solve_policy",
        "PolicySolution",
        "Trajectory",
        "policy_table",
    ):
        assert hasattr(solver, name), name
    assert ACTIONS == ("up", "right", "down", "left")


def test_solution_fields():
    g = grid("M1")
    sol = solve_policy(g, "mdp_s")
    assert isinstance(sol, PolicySolution) and sol.policy == "mdp_s"
    assert sol.steps == sol.expected_moves - 1
    assert set(sol.psi) == set(g.open_cells) == set(sol.action_probs) == set(sol.cell_error)
    assert set(sol.visits) == set(g.open_cells) == set(sol.observer_psi)
    assert sol.psi["J10"] == ["down", "left", "right", "up"]
    for cell, probs in sol.action_probs.items():
        assert list(probs) == list(ACTIONS)
        assert sum(probs.values()) == pytest.approx(1.0)
        if cell not in g.goals:
            assert {a for a, p in probs.items() if p > 0} == set(sol.psi[cell])
    assert all(0.0 <= e <= 1.0 for e in sol.cell_error.values())
    assert sol.visits["C1"] == pytest.approx(1.0) and sol.visits["J10"] == pytest.approx(1.0)
    assert sol.cell_error["F4"] == pytest.approx(0.5)


def test_mdp_b_visits_a_single_path():
    sol = solve_policy(grid("M1"), "mdp_b:urdl")
    visited = {c: v for c, v in sol.visits.items() if v > 0}
    assert all(v == pytest.approx(1.0) for v in visited.values())
    assert len(visited) == sol.expected_moves + 1


def test_random_policy_never_hits_a_wall():
    g = grid("M1")
    sol = solve_policy(g, "random")
    assert sol.psi["C1"] == ["up"] and sol.psi["C3"] == ["down", "left", "right"]
    run = sol.sample(np.random.default_rng(1))
    assert run.cells[-1] == "J10"
    assert all(a != b for a, b in zip(run.cells, run.cells[1:], strict=False))


def test_mix_lambda_zero_is_the_task_policy():
    g = grid("M1")
    assert solve_policy(g, "pred_action", mix_lambda=0.0).psi == solve_policy(g, "mdp_s").psi
    assert solve_policy(g, "pred_action", mix_lambda=1.0).psi == solve_policy(g, "pred_action").psi


def test_softmax_observer():
    g = grid("M1")
    cold = solve_policy(g, "pred_action", softmax_tau=1e-4)
    # a near-greedy softmax observer predicts as mdp_s does
    assert cold.psi == solve_policy(g, "pred_action").psi
    hot = solve_policy(g, "mdp_s", softmax_tau=1.0)
    assert 0 < hot.err_p and hot.psi == solve_policy(g, "mdp_s").psi
    with pytest.raises(ValueError):
        solve_policy(g, "mdp_s", softmax_tau=0.0)


def test_discounted_maze_still_counts_moves():
    sol = solve_policy(grid("M3"), "pred_action", gamma=0.99)
    assert sol.steps == 15
    # the paper (M3): with gamma = 1 no preference at B7 between corridor-then-room (right) and
    # room-then-corridor (down); with gamma < 1 the corridor first, as errors come later
    assert sol.psi["B7"] == ["right"]
    assert solve_policy(grid("M3"), "pred_action").psi["B7"] == ["down", "right"]


def test_bad_policy_names():
    for bad in ("mdp_b", "mdp_b:ur", "mdp_s:x", "optimal"):
        with pytest.raises(ValueError):
            solve_policy(grid("M1"), bad)

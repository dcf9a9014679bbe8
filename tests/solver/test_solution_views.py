"""What a server stores and an analysis fits: trajectories' states, the task's Q per state key."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from solver import ACTIONS, solve_policy
from solver.policies import default_eta, softmax_policy
from solver.value_iteration import q_values

from ._paper import grid

# (grid, policy, seed, max_moves) -> (moves, sha256 of [cells, actions]) sampled before states were
# added to Trajectory: a seed must keep giving the run the server stored.
GOLDEN = {
    ("M5", "mdp_s", 5, 10_000): (17, "a12dc369a0766b5e"),
    ("M8", "pred_state", 3, 10_000): (8, "41b9c060caeefcfe"),
    ("M8", "mdp_s", 7, 10_000): (8, "646cbcecaf1069da"),
    ("M6", "mdp_b:drul", 2, 10_000): (85, "7640a79ce2e4012b"),
    ("F1", "mdp_s", 1, 40): (40, "3315a2061e4fa886"),
    ("F3", "pred_action", 4, 60): (60, "e29780bbfefefcd7"),
    ("M1", "random", 9, 10_000): (734, "71c2e2379faee1be"),
}


@pytest.mark.parametrize("key", list(GOLDEN), ids=str)
def test_sampled_runs_are_unchanged_for_a_seed(key):
    name, policy, seed, max_moves = key
    run = solve_policy(grid(name), policy).sample(np.random.default_rng(seed), max_moves=max_moves)
    digest = hashlib.sha256(json.dumps([run.cells, run.actions]).encode()).hexdigest()[:16]
    assert (run.moves, digest) == GOLDEN[key]


@pytest.mark.parametrize("name", ["M1", "M8"])
def test_maze_states_are_the_cells(name):
    run = solve_policy(grid(name), "mdp_s").sample(np.random.default_rng(1))
    assert run.states == run.cells


def test_firefighter_states_carry_the_tank():
    g = grid("F1")
    run = solve_policy(g, "mdp_s").sample(np.random.default_rng(1), max_moves=60)
    assert len(run.states) == len(run.cells) == run.moves + 1
    assert run.states[0] == f"{g.start}:empty"
    tank = "empty"
    for state, cell in zip(run.states, run.cells, strict=True):
        if cell in g.waters:
            tank = "full"
        elif cell in g.fires:
            tank = "empty"
        assert state == f"{cell}:{tank}"
    assert {s.split(":")[1] for s in run.states} == {"empty", "full"}


@pytest.mark.parametrize("name", ["M1", "M8", "F2"])
def test_task_q_is_the_task_mdps_q(name):
    sol = solve_policy(grid(name), "pred_action")
    mdp, keys = sol.model.mdp, sol.model.state_keys
    V = sol.arrays.task.V
    Q = q_values(mdp, V)
    eta = default_eta(1e-3, mdp.gamma)
    assert set(sol.task_q) == set(keys)
    for i, k in enumerate(keys):
        assert list(sol.task_q[k]) == list(ACTIONS)
        assert [sol.task_q[k][a] for a in ACTIONS] == pytest.approx(Q[i].tolist(), abs=1e-9)
        if mdp.terminal.size and mdp.terminal[i]:
            assert set(sol.task_q[k].values()) == {0.0}
        else:
            # V is VI's last iterate, Q one backup later: they differ by the residual (< eta)
            assert max(sol.task_q[k].values()) == pytest.approx(V[i], abs=eta)
        best = max(sol.task_q[k].values())
        # psi of the task = the actions within 2 epsilon of the best Q
        assert (
            sorted(a for a, q in sol.task_q[k].items() if q >= best - 2e-3) == sol.observer_psi[k]
        )


def test_task_q_by_hand_on_m1():
    q = solve_policy(grid("M1"), "mdp_s").task_q
    # F4, the room's bottom-left corner: up and right tie; left bumps (-1, stays); down steps back
    # to F3, 2 moves (0.08) worse
    assert q["F4"]["up"] == q["F4"]["right"]
    assert q["F4"]["left"] == pytest.approx(q["F4"]["up"] - 1.0)
    assert q["F4"]["down"] == pytest.approx(q["F4"]["up"] - 0.08)
    assert q["I10"]["right"] == pytest.approx(1.0)  # entering the goal J10


def test_a_softmax_observer_can_be_rebuilt_from_task_q():
    sol = solve_policy(grid("M3"), "pred_action", softmax_tau=0.3)
    keys = sol.model.state_keys
    Q = np.array([[sol.task_q[k][a] for a in ACTIONS] for k in keys])
    rebuilt = softmax_policy(Q, 0.3, sol.model.mdp.terminal)
    np.testing.assert_allclose(rebuilt, sol.arrays.observer, atol=1e-12)

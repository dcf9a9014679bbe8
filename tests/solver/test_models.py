"""Invariants of the paper's models, swept over every state of every grid of the config."""

from __future__ import annotations

import numpy as np
import pytest

from solver.models import GOAL_REWARD, MOVE_REWARD, MOVES, WALL_REWARD, build_model
from solver.policies import (
    compute_policy,
    default_eta,
    epsilon_optimal_sets,
    prediction_reward,
    solve_values,
)
from solver.sparse import ACTIONS
from solver.value_iteration import q_values

from ._paper import all_grid_names, grid

NAMES = all_grid_names()


@pytest.fixture(scope="module", params=[(n, p) for n in NAMES for p in (0.5, 0.3)], ids=str)
def model(request):
    name, p = request.param
    return build_model(grid(name), p_slip=p)


def test_rows_of_t_sum_to_one(model):
    np.testing.assert_allclose(model.mdp.prob.sum(axis=2), 1.0, atol=1e-12)
    assert (model.mdp.prob >= 0).all()


def test_no_move_ends_in_a_wall_and_moves_follow_the_action(model):
    g = model.grid
    mdp = model.mdp
    xy = model.cell_xy[model.state_cell]
    for s in range(mdp.n_states):
        x, y = xy[s]
        for a, (dx, dy) in enumerate(MOVES):
            for k in range(mdp.succ.shape[2]):
                if mdp.prob[s, a, k] == 0.0:
                    continue
                x2, y2 = xy[mdp.succ[s, a, k]]
                assert not g.is_wall(x2, y2)
                if mdp.terminal.size and mdp.terminal[s]:
                    assert (x2, y2) == (x, y)
                    continue
                steps = (x2 - x) * dx + (y2 - y) * dy
                assert (x2 - x, y2 - y) == (steps * dx, steps * dy)  # along the action
                if model.hits_wall[s, a]:
                    assert steps == 0 and g.is_wall(x + dx, y + dy)
                    assert mdp.reward[s, a, k] == WALL_REWARD
                else:
                    assert steps in (1, 2)
                    if steps == 2:  # slide: from a slippery cell, over a free cell
                        assert g.char_at(x, y) == "~" and not g.is_wall(x + dx, y + dy)
                        assert mdp.prob[s, a, k] == pytest.approx(model.p_slip)


def test_rewards_follow_the_paper(model):
    mdp = model.mdp
    live = mdp.prob > 0
    allowed = {MOVE_REWARD, WALL_REWARD, GOAL_REWARD, 0.0}
    assert set(np.unique(mdp.reward[live])) <= allowed
    if model.grid.kind == "maze":
        term = mdp.terminal
        assert (mdp.reward[term] == 0).all()
        assert (mdp.succ[term] == np.flatnonzero(term)[:, None, None]).all()
        enters = term[mdp.succ] & ~term[:, None, None] & live
        assert (mdp.reward[enters] == GOAL_REWARD).all()
    else:
        full = model.state_full
        fire_cells = {model.grid.coords(c) for c in model.grid.goals}
        xy = model.cell_xy[model.state_cell]
        for s, a, k in zip(*np.nonzero(live), strict=True):
            dest = tuple(xy[mdp.succ[s, a, k]])
            reaches_fire = dest in fire_cells and not model.hits_wall[s, a]
            assert (mdp.reward[s, a, k] == GOAL_REWARD) == (reaches_fire and full[s])
            if reaches_fire:
                assert not model.state_full[mdp.succ[s, a, k]]


def test_bellman_residual_after_solving(model):
    mdp = model.mdp
    eps = 1e-3
    res = solve_values(mdp, epsilon=eps)
    backup = q_values(mdp, res.V).max(axis=1)
    if mdp.terminal.size:
        backup[mdp.terminal] = 0.0
    assert np.max(np.abs(backup - res.V)) <= 10 * default_eta(eps, mdp.gamma)
    psi = epsilon_optimal_sets(res, mdp.terminal, eps)
    assert psi.any(axis=1).all()
    # psi never contains a wall hit where a real move exists (wall costs -1, a move -0.04)
    live = ~mdp.terminal if mdp.terminal.size else np.ones(mdp.n_states, dtype=bool)
    assert not (psi & model.hits_wall)[live].any()


def test_pomdp_bellman_residual_after_solving(model):
    arrays = compute_policy(model.mdp, "pred_action", start=model.start_state)
    pomdp = model.mdp.with_reward(prediction_reward(model.mdp, arrays.observer, "action"))
    V = arrays.pred_value.V
    backup = q_values(pomdp, V).max(axis=1)
    if pomdp.terminal.size:
        backup[pomdp.terminal] = 0.0
    assert np.max(np.abs(backup - V)) <= 10 * default_eta(1e-3, pomdp.gamma)


def test_prediction_reward_is_pred_minus_one():
    model = build_model(grid("M1"))
    arrays = compute_policy(model.mdp, "mdp_s", start=model.start_state)
    r = prediction_reward(model.mdp, arrays.observer, "action")
    s = model.state_index("F4")  # room corner: up and right are both optimal
    assert [ACTIONS[a] for a in np.flatnonzero(arrays.task_psi[s])] == ["up", "right"]
    assert r[s, 0, 0] == r[s, 1, 0] == -0.5
    assert r[s, 2, 0] == r[s, 3, 0] == -1.0
    assert (r[model.mdp.terminal] == 0).all()


def test_slippery_cell_moves_two_cells_with_probability_p():
    model = build_model(grid("M8"), p_slip=0.5)
    s = model.state_index("C1")
    right = ACTIONS.index("right")
    outcomes = {
        model.state_keys[model.mdp.succ[s, right, k]]: model.mdp.prob[s, right, k] for k in range(2)
    }
    assert outcomes == {"D1": 0.5, "E1": 0.5}
    # I1 -> K1 slides onto the goal; moving up from a slippery cell hits the wall
    s = model.state_index("I1")
    assert {model.state_keys[model.mdp.succ[s, right, k]] for k in range(2)} == {"J1", "K1"}
    assert model.hits_wall[s, ACTIONS.index("up")]


def test_firefighter_states_carry_the_tank():
    model = build_model(grid("F1"))
    assert model.mdp.gamma == 0.99 and not model.mdp.terminal.any()
    assert model.state_keys[model.start_state] == "B8:empty"
    down = ACTIONS.index("down")
    s = model.state_index("B8:empty")
    assert model.state_keys[model.mdp.succ[s, down, 0]] == "B7:full"  # water fills
    s = model.state_index("J3:full")
    assert model.state_keys[model.mdp.succ[s, down, 0]] == "J2:empty"  # fire empties
    assert model.mdp.reward[s, down, 0] == 1.0
    s = model.state_index("J3:empty")
    assert model.mdp.reward[s, down, 0] == MOVE_REWARD

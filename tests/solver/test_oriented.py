"""The oriented robot (the paper's Discussion): invariants swept over every state and action of the
paper's mazes and of random layouts, a corridor checked by hand, and every policy family on it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from solver import (
    HEADINGS,
    ORIENTED_ACTIONS,
    LayoutError,
    parse_grid,
    solve_policies,
    solve_policy,
)
from solver.models import GOAL_REWARD, MOVE_REWARD, MOVES, WALL_REWARD, build_model
from solver.policies import default_eta, epsilon_optimal_sets, solve_values
from solver.value_iteration import q_values

from ._paper import config
from .test_random_layouts import layouts

PAPER_MAZES = ["M1", "M2", "M3", "M4", "M5"]
FORWARD, LEFT, RIGHT = (ORIENTED_ACTIONS.index(a) for a in ("forward", "turn_left", "turn_right"))
CORRIDOR = """\
######
#S..G#
######"""


def oriented(name: str, **kw):
    entry = config()["mazes"][name]
    return parse_grid(entry["layout"], kind="oriented", start=entry.get("start"), name=name, **kw)


def check_invariants(grid, p_slip):
    """Every (state, action, outcome) of the oriented model against the rules, and forward against
    the maze model's move in the heading's direction."""
    model = build_model(grid, p_slip=p_slip)
    maze = build_model(parse_grid("\n".join(grid.rows), start=grid.start), p_slip=p_slip)
    mdp, mz = model.mdp, maze.mdp
    C = model.cell_xy.shape[0]
    assert model.actions == ORIENTED_ACTIONS and mdp.n_states == 4 * C and mdp.n_actions == 3
    assert model.letters == "flr"
    np.testing.assert_allclose(mdp.prob.sum(axis=2), 1.0, atol=1e-12)
    assert (mdp.prob >= 0).all()
    xy = model.cell_xy[model.state_cell]
    heading = model.state_heading
    assert model.state_keys == [f"{n}:{h}" for n in model.cell_names for h in HEADINGS]
    assert model.state_keys[model.start_state] == f"{grid.start}:{grid.start_heading}"
    goals = {grid.coords(g) for g in grid.goals}
    for s in range(mdp.n_states):
        c, h = int(model.state_cell[s]), int(heading[s])
        assert model.state_keys[s] == f"{model.cell_names[c]}:{HEADINGS[h]}"
        live = mdp.prob[s] > 0
        if tuple(xy[s]) in goals:  # absorbing whatever the heading
            assert mdp.terminal[s]
            assert (mdp.succ[s][live] == s).all() and (mdp.reward[s] == 0).all()
            continue
        assert not mdp.terminal[s]
        for a, turn in ((LEFT, -1), (RIGHT, 1)):
            (k,) = np.flatnonzero(live[a])  # one outcome
            t = mdp.succ[s, a, k]
            assert mdp.prob[s, a, k] == 1.0 and mdp.reward[s, a, k] == MOVE_REWARD
            assert model.state_cell[t] == c and heading[t] == (h + turn) % 4
            assert not model.hits_wall[s, a]
        dx, dy = MOVES[h]
        outcomes = {}
        for k in np.flatnonzero(live[FORWARD]):
            t = int(mdp.succ[s, FORWARD, k])
            assert heading[t] == h  # forward keeps the heading
            x2, y2 = xy[t]
            assert not grid.is_wall(x2, y2)
            steps = (x2 - xy[s][0]) * dx + (y2 - xy[s][1]) * dy
            assert (x2 - xy[s][0], y2 - xy[s][1]) == (steps * dx, steps * dy)
            r = mdp.reward[s, FORWARD, k]
            if model.hits_wall[s, FORWARD]:
                assert t == s and r == WALL_REWARD and grid.is_wall(xy[s][0] + dx, xy[s][1] + dy)
            else:
                assert steps in (1, 2)
                assert r == (GOAL_REWARD if (x2, y2) in goals else MOVE_REWARD)
                if steps == 2:
                    assert grid.char_at(*xy[s]) == "~"
                    assert mdp.prob[s, FORWARD, k] == pytest.approx(p_slip)
            outcomes[int(model.state_cell[t])] = (
                outcomes.get(int(model.state_cell[t]), (0.0, r))[0] + mdp.prob[s, FORWARD, k],
                r,
            )
        # the same move as the maze robot's action in the heading's direction
        expected = {}
        for k in np.flatnonzero(mz.prob[c, h] > 0):
            t = int(mz.succ[c, h, k])
            expected[t] = (expected.get(t, (0.0, 0.0))[0] + mz.prob[c, h, k], mz.reward[c, h, k])
        assert outcomes == expected  # same arithmetic in both models: exactly equal
        assert model.hits_wall[s, FORWARD] == maze.hits_wall[c, h]
    return model


@pytest.mark.parametrize("p", [0.5, 0.3])
@pytest.mark.parametrize("name", PAPER_MAZES + ["M6", "M7", "M8"])
def test_invariants_on_the_paper_mazes(name, p):
    check_invariants(oriented(name), p)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(layouts(), st.sampled_from([0.0, 0.5, 0.8]), st.sampled_from(tuple(HEADINGS)))
def test_invariants_and_identities_on_random_layouts(text, p, heading):
    try:
        grid = parse_grid(text, kind="oriented", start_heading=heading)
    except LayoutError as exc:
        assert "unreachable from the start" in str(exc)
        return
    model = check_invariants(grid, p)
    res = solve_values(model.mdp)
    backup = q_values(model.mdp, res.V).max(axis=1)
    backup[model.mdp.terminal] = 0.0
    assert np.max(np.abs(backup - res.V)) <= 10 * default_eta(1e-3, 1.0)
    # a bump (-1, state kept) is never epsilon-optimal: turning there and back costs 0.08
    psi = epsilon_optimal_sets(res, model.mdp.terminal, 1e-3)
    assert not (psi & model.hits_wall)[~model.mdp.terminal].any()
    sols = solve_policies(grid, ["mdp_s", "mdp_b:rfl", "pred_action", "random"], p_slip=p)
    for sol in sols.values():
        assert sol.steps == pytest.approx(sol.expected_moves - 1)
        total = sum(sol.visits[k] * sol.cell_error[k] for k in sol.visits)
        assert total == pytest.approx(sol.err_p, abs=1e-7)
        run = sol.sample(np.random.default_rng(0))
        assert run.cells[-1] in grid.goals
        assert all(a in sol.psi[k] for k, a in zip(run.states, run.actions, strict=False))
    assert sols["pred_action"].err_p <= sols["mdp_s"].err_p + 1e-6
    assert sols["pred_action"].err_p <= sols["mdp_b:rfl"].err_p + 1e-6


# ---- a corridor by hand: B1 .. D1 then the goal E1 --------------------------------------------


@pytest.mark.parametrize(
    "heading,first,moves,value",
    [
        ("E", ["forward"], 3, 1 - 2 * 0.04),  # forward x 3: two moves, then +1 entering the goal
        ("N", ["turn_right"], 4, 1 - 3 * 0.04),  # one turn first
        ("S", ["turn_left"], 4, 1 - 3 * 0.04),
        ("W", ["turn_left", "turn_right"], 5, 1 - 4 * 0.04),  # two turns, either way round
    ],
)
def test_corridor_by_hand(heading, first, moves, value):
    grid = parse_grid(CORRIDOR, kind="oriented", start_heading=heading)
    sol = solve_policy(grid, "mdp_s")
    start = f"B1:{heading}"
    assert sol.psi[start] == first
    assert sol.expected_moves == moves and sol.steps == moves - 1
    assert sol.arrays.task.V[sol.model.start_state] == pytest.approx(value)
    assert sol.task_q[start][first[0]] == pytest.approx(value)
    # the observer predicts psi; only facing West are there two (equally likely) first actions
    assert sol.err_p == (0.5 if heading == "W" else 0.0)
    assert solve_policy(grid, "pred_action").err_p == sol.err_p
    assert solve_policy(grid, "mdp_b:lrf").steps == moves - 1


def test_corridor_runs_carry_the_heading():
    grid = parse_grid(CORRIDOR, kind="oriented", start_heading="N")
    run = solve_policy(grid, "mdp_s").sample(np.random.default_rng(0))
    assert run.actions == ["turn_right", "forward", "forward", "forward"]
    assert run.cells == ["B1", "B1", "C1", "D1", "E1"]
    assert run.states == ["B1:N", "B1:E", "C1:E", "D1:E", "E1:E"]


def test_corridor_bump_and_terminal():
    model = build_model(parse_grid(CORRIDOR, kind="oriented"))
    s = model.state_index("B1:N")
    assert model.hits_wall[s].tolist() == [True, False, False]
    assert model.mdp.succ[s, FORWARD, 0] == s and model.mdp.reward[s, FORWARD, 0] == -1.0
    s = model.state_index("D1:E")
    assert model.state_keys[model.mdp.succ[s, FORWARD, 0]] == "E1:E"
    assert model.mdp.reward[s, FORWARD, 0] == 1.0
    assert model.mdp.terminal[[model.state_index(f"E1:{h}") for h in HEADINGS]].all()
    sol = solve_policy(model.grid, "mdp_s")
    assert sol.psi["E1:S"] == ["forward", "turn_left", "turn_right"]
    assert sol.task_q["E1:S"] == {"forward": 0.0, "turn_left": 0.0, "turn_right": 0.0}


def test_the_default_heading_is_north_and_is_checked():
    assert parse_grid(CORRIDOR, kind="oriented").start_heading == "N"
    assert parse_grid(CORRIDOR).start_heading == ""
    for bad in ("n", "NE", "X", ""):
        with pytest.raises(LayoutError, match="start heading"):
            parse_grid(CORRIDOR, kind="oriented", start_heading=bad)
    with pytest.raises(LayoutError, match="only oriented grids have a heading"):
        parse_grid(CORRIDOR, start_heading="E")


def test_orders_use_the_models_letters():
    grid = parse_grid(CORRIDOR, kind="oriented")
    with pytest.raises(ValueError, match="permutation of the letters f l r"):
        solve_policy(grid, "mdp_b:urdl")
    with pytest.raises(ValueError, match="permutation of the letters u r d l"):
        solve_policy(parse_grid(CORRIDOR), "mdp_b:flr")


# ---- every policy family on the paper's mazes, oriented ----------------------------------------


@pytest.fixture(scope="module", params=PAPER_MAZES)
def family(request):
    grid = oriented(request.param)
    names = ["mdp_s", "mdp_b:flr", "mdp_b:lrf", "mdp_b:rfl", "pred_action", "pred_state", "random"]
    return grid, solve_policies(grid, names)


def test_every_family_solves_and_scores(family):
    grid, sols = family
    keys = [f"{c}:{h}" for c in grid.open_cells for h in HEADINGS]
    for name, sol in sols.items():
        assert set(sol.psi) == set(keys) == set(sol.action_probs) == set(sol.task_q)
        assert set(sol.visits) == set(keys) == set(sol.cell_error)
        assert all(list(p) == list(ORIENTED_ACTIONS) for p in sol.action_probs.values())
        assert sol.steps == pytest.approx(sol.expected_moves - 1)
        total = sum(sol.visits[k] * sol.cell_error[k] for k in sol.visits)
        assert total == pytest.approx(sol.err_p, abs=1e-7)
        goals = [f"{g}:{h}" for g in grid.goals for h in HEADINGS]
        assert sum(sol.visits[k] for k in goals) == pytest.approx(1.0)
        rng = np.random.default_rng(3)
        for _ in range(5 if name == "random" else 20):
            run = sol.sample(rng)
            assert len(run.states) == len(run.cells) == len(run.actions) + 1
            assert run.cells[-1] in grid.goals and run.states[0] == f"{grid.start}:N"
            assert all(k.split(":")[0] == c for k, c in zip(run.states, run.cells, strict=True))
            assert all(a in sol.psi[k] for k, a in zip(run.states, run.actions, strict=False))
        if name.startswith("mdp_b"):
            live = [k for k in keys if k.split(":")[0] not in grid.goals]
            assert all(len(sol.psi[k]) == 1 for k in live)
            assert sol.steps == sols["mdp_s"].steps  # every ordering follows a shortest path
    assert sols["pred_action"].err_p <= min(s.err_p for s in sols.values()) + 1e-9


def test_straight_lines_are_preferred():
    """Turns cost like moves, so an epsilon-optimal run turns as few times as the maze allows: in
    an open room from one corner to the other, facing North, exactly once."""
    room = "#######\n#....G#\n#.....#\n#.....#\n#S....#\n#######"
    sol = solve_policy(parse_grid(room, kind="oriented"), "mdp_s")
    turns = sum(
        sol.visits[k] * (p["turn_left"] + p["turn_right"])
        for k, p in sol.action_probs.items()
        if not k.startswith("F4:")  # the goal: no action is taken there
    )
    assert turns == pytest.approx(1.0)
    assert sol.steps == 3 + 4 + 1 - 1  # 3 up, 4 right, 1 turn; the first response not counted
    # the maze robot, at the same steps, zigzags as mdp_s: its observer errs more
    maze = solve_policy(parse_grid(room), "mdp_s")
    assert sol.err_p < maze.err_p


def test_softmax_and_mix_on_an_oriented_maze():
    grid = oriented("M1")
    plain = solve_policy(grid, "pred_action")
    assert solve_policy(grid, "pred_action", mix_lambda=1.0).psi == plain.psi
    assert solve_policy(grid, "pred_action", softmax_tau=1e-4).psi == plain.psi
    task = solve_policy(grid, "mdp_s")
    zero = solve_policy(grid, "pred_action", mix_lambda=0.0)
    assert zero.psi == task.psi
    hot = solve_policy(grid, "pred_state", softmax_tau=0.5)
    assert hot.steps >= task.steps and np.isfinite(hot.err_p)

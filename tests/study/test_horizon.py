"""The model's expected errors over a trial of a fixed number of moves (server/study/horizon.py),
against the solver's own numbers where they must agree and against sampled trajectories."""

from __future__ import annotations

import math

import numpy as np

from server.study.config import load_config
from server.study.horizon import horizon_stats
from server.study.runtime import build_runtime, solve_all
from solver import parse_grid, solve_policy
from tests.study.texts import FIREFIGHTER

CORRIDOR = "#######\n#S.~.G#\n#.....#\n#######"


def test_a_long_enough_horizon_is_the_solvers_undiscounted_err_p() -> None:
    """In a maze every run ends at the goal (cell_error 0 there): past the longest run, the
    finite-horizon errors are -V(s0) itself, and the visits the solver's."""
    grid = parse_grid(CORRIDOR, kind="maze")
    for policy in ("mdp_s", "pred_action", "random"):
        sol = solve_policy(grid, policy)
        stats = horizon_stats(sol, 2000)
        assert math.isclose(stats.err_p, sol.err_p, abs_tol=1e-9), policy
        start = grid.start
        assert math.isclose(stats.visits[start], sol.visits[start], rel_tol=1e-9)


def test_one_move_is_the_start_cells_error() -> None:
    sol = solve_policy(parse_grid(CORRIDOR, kind="maze"), "mdp_s")
    stats = horizon_stats(sol, 1)
    assert stats.err_p == sol.cell_error[sol.grid.start] and sum(stats.visits.values()) == 1.0


def test_firefighter_horizon_against_sampled_trajectories() -> None:
    """The expected errors of 40 moves on F1 against the mean cell_error along 4000 sampled
    runs (the same policy's samples, as the server draws them): within 4 standard errors."""
    loaded = load_config(FIREFIGHTER)
    solutions = solve_all(loaded)
    runtime = build_runtime(loaded, solutions, 1)
    sol = solutions[("F1", "pred_action")]
    expected = runtime.model_err_p("F1", "pred_action")
    assert expected == horizon_stats(sol, 40).err_p
    assert runtime.model_steps("F1", "pred_action") == 39.0
    assert math.isclose(sum(runtime.model_visits("F1", "mdp_s").values()), 40.0)
    # the solver's discounted err_p (about 100 moves) is not what a 40-move trial shows
    assert sol.err_p > expected + 1.0
    rng = np.random.default_rng(1)
    totals = []
    for _ in range(4000):
        traj = sol.sample(rng, max_moves=40)
        totals.append(sum(sol.cell_error[s] for s in traj.states[:-1]))
    m, s = float(np.mean(totals)), float(np.std(totals, ddof=1)) / math.sqrt(len(totals))
    assert abs(m - expected) <= 4 * s + 1e-12, (m, expected, s)
    # mdp_b: the mean over its orderings, as for a maze
    orders = loaded.condition_orders["mdp_b"]
    per_order = [horizon_stats(solutions[("F1", f"mdp_b:{o}")], 40).err_p for o in orders]
    assert math.isclose(runtime.model_err_p("F1", "mdp_b"), float(np.mean(per_order)))

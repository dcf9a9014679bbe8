"""Table 1 model columns (steps, err_p) reproduced from the paper's config."""

from __future__ import annotations

import itertools

import pytest

from solver import policy_table, solve_policy
from solver.evaluation import config_orders

from ._paper import config, grid, table1

PAPER_MAZES = ["M1", "M2", "M3", "M4", "M5"]
RECONSTRUCTED = ["M6", "M7"]


@pytest.fixture(scope="module")
def rows() -> dict[tuple[str, str], dict]:
    return {(r["maze"], r["policy"]): r for r in policy_table(config())}


def test_table_covers_every_test_maze_and_policy(rows):
    mazes = [n for n, e in config()["mazes"].items() if e.get("test_phase")]
    assert mazes == ["M1", "M2", "M3", "M4", "M5", "M6", "M7"]
    assert set(rows) == {(m, p) for m in mazes for p in ("mdp_s", "mdp_b", "pred_action")}
    for r in rows.values():
        assert set(r) == {"maze", "policy", "steps", "err_p"}


@pytest.mark.parametrize(
    "maze,policy", list(itertools.product(PAPER_MAZES, ["mdp_s", "mdp_b", "pred_action"]))
)
def test_paper_mazes_match_table1(rows, maze, policy):
    steps, err_p = table1()[(maze, policy)]
    assert rows[(maze, policy)]["steps"] == pytest.approx(steps, abs=1e-6)
    assert rows[(maze, policy)]["err_p"] == pytest.approx(err_p, abs=1e-6)


@pytest.mark.parametrize(
    "maze,policy", list(itertools.product(RECONSTRUCTED, ["mdp_s", "mdp_b", "pred_action"]))
)
def test_reconstructions_have_published_steps_and_close_errors(rows, maze, policy):
    steps, err_p = table1()[(maze, policy)]
    assert rows[(maze, policy)]["steps"] == steps
    assert abs(rows[(maze, policy)]["err_p"] - err_p) <= 0.15 * err_p


def test_reconstructions_are_marked():
    for name in ("M6", "M7"):
        assert config()["mazes"][name]["reconstruction"] is True
    for name in ("F1", "F2", "F3"):
        assert config()["firefighter"][name]["reconstruction"] is True


def test_m6_pomdp_takes_the_longer_corridor():
    """The pOAMDP trades 2 extra moves for far fewer expected errors (the paper's M1 and M6)."""
    s = solve_policy(grid("M6"), "mdp_s")
    p = solve_policy(grid("M6"), "pred_action")
    assert p.expected_moves == pytest.approx(s.expected_moves + 2)
    assert p.err_p < s.err_p / 3


def test_each_mdp_b_ordering_is_one_deterministic_path():
    for maze in PAPER_MAZES:
        for order in config_orders(config()):
            sol = solve_policy(grid(maze), f"mdp_b:{order}")
            assert all(len(v) == 1 for k, v in sol.psi.items() if k not in grid(maze).goals)
            assert sol.steps == pytest.approx(table1()[(maze, "mdp_b")][0])


def test_the_orderings_are_four_distinct_permutations():
    orders = config_orders(config())
    assert len(orders) == 4 == len(set(orders))
    assert all(sorted(o) == sorted("urdl") for o in orders)


def test_err_p_is_the_sum_of_per_cell_errors_along_the_visits():
    """err_p = sum_s visits(s) * P(misprediction at s): two routes to the same number."""
    for maze in ("M1", "M4", "M8"):
        sol = solve_policy(grid(maze), "mdp_s")
        total = sum(sol.visits[c] * sol.cell_error[c] for c in sol.visits)
        assert total == pytest.approx(sol.err_p, abs=1e-9)

"""Trajectory sampling from an explicit numpy Generator, slippery dynamics included."""

from __future__ import annotations

import numpy as np
import pytest

from solver import parse_grid, solve_policy

from ._paper import grid

SLIDE = """\
###########
#S~~~~~~~G#
###########"""


@pytest.mark.parametrize("name", ["M1", "M4", "M6", "M8"])
@pytest.mark.parametrize("policy", ["mdp_s", "mdp_b:lurd", "pred_action", "pred_state"])
def test_runs_reach_the_goal_following_psi(name, policy):
    g = grid(name)
    sol = solve_policy(g, policy)
    rng = np.random.default_rng(11)
    lengths = []
    for _ in range(30):
        run = sol.sample(rng)
        assert run.cells[0] == g.start and run.cells[-1] in g.goals
        assert len(run.cells) == len(run.actions) + 1
        for cell, action in zip(run.cells, run.actions, strict=False):
            assert action in sol.psi[cell]
        lengths.append(run.moves)
    assert np.mean(lengths) == pytest.approx(sol.expected_moves, rel=0.25)


def test_same_seed_same_run():
    sol = solve_policy(grid("M5"), "mdp_s")
    a = sol.sample(np.random.default_rng(5))
    b = sol.sample(np.random.default_rng(5))
    assert a == b


@pytest.mark.parametrize("p", [0.5, 0.2])
def test_two_cell_moves_happen_at_rate_p(p):
    g = parse_grid(SLIDE)
    sol = solve_policy(g, "mdp_s", p_slip=p)
    rng = np.random.default_rng(2024)
    slides = moves = 0
    for _ in range(400):
        run = sol.sample(rng)
        for a, b in zip(run.cells, run.cells[1:], strict=False):
            xa, xb = g.coords(a)[0], g.coords(b)[0]
            if g.char_at(*g.coords(a)) == "~" and b != "J1" and xb - xa != 0:
                moves += 1
                slides += xb - xa == 2
    n = moves
    assert n > 500
    sd = (p * (1 - p) / n) ** 0.5
    assert abs(slides / n - p) < 4 * sd
    # expected moves of the model agree with the sampled ones
    assert sol.expected_moves == pytest.approx(
        np.mean([solve_policy(g, "mdp_s", p_slip=p).sample(rng).moves for _ in range(400)]),
        rel=0.1,
    )


def test_max_moves_cuts_runs():
    sol = solve_policy(grid("M6"), "mdp_s")
    run = sol.sample(np.random.default_rng(0), max_moves=5)
    assert run.moves == 5 and len(run.cells) == 6

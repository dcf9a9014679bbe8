"""Firefighter behaviours the paper reports (on the reconstructed grids F1-F3)."""

from __future__ import annotations

import numpy as np
import pytest

from solver import solve_policy

from ._paper import grid

ROOM_F1 = {f"{c}{r}" for c in "DEFG" for r in range(3, 8)}


def arrivals(cells: list[str], targets: set[str]) -> list[str]:
    """Cells of targets entered along a run (consecutive duplicates = staying, not arriving)."""
    return [c for prev, c in zip(cells, cells[1:], strict=False) if c in targets and c != prev]


@pytest.mark.parametrize("name", ["F1", "F2", "F3"])
def test_mdp_policy_shuttles_between_water_and_fire(name):
    g = grid(name)
    sol = solve_policy(g, "mdp_s")
    run = sol.sample(np.random.default_rng(7), max_moves=400)
    assert run.moves == 400  # no terminal: runs are cut at max_moves
    hits = arrivals(run.cells, set(g.goals) | set(g.waters))
    kinds = ["F" if c in g.goals else "W" for c in hits]
    assert len(kinds) >= 20
    # after the first refill, fire and water alternate: never twice the same kind in a row
    first_w = kinds.index("W")
    tail = kinds[first_w:]
    assert all(a != b for a, b in zip(tail, tail[1:], strict=False))


def test_f1_mdp_goes_through_the_room_and_pomdp_takes_the_corridor():
    mdp_s = solve_policy(grid("F1"), "mdp_s")
    pred = solve_policy(grid("F1"), "pred_action")
    assert mdp_s.psi["B7:full"] == ["right"]  # into the room (13 moves to the fire)
    assert pred.psi["B7:full"] == ["down"]  # the corridor (15 moves)
    assert pred.psi["J1:empty"] == ["left"]  # and back along the corridor
    run = pred.sample(np.random.default_rng(3), max_moves=300)
    assert not ROOM_F1 & set(run.cells)
    assert {"B1", "J1"} <= set(run.cells)
    run = mdp_s.sample(np.random.default_rng(3), max_moves=300)
    assert "B1" not in run.cells and ROOM_F1 & set(run.cells)
    assert pred.err_p < mdp_s.err_p


def test_f3_pomdp_prefers_the_far_fire_and_water():
    g = grid("F3")
    assert "B1" in g.goals and "E8" in g.waters
    pred = solve_policy(g, "pred_action")
    # with an empty tank at G5 the observer expects the closer water J4; the pOAMDP goes for E8
    assert set(pred.observer_psi["G5:empty"]) == {"down", "right"}
    assert set(pred.psi["G5:empty"]) <= {"left", "up"}
    run = pred.sample(np.random.default_rng(0), max_moves=300)
    late = set(run.cells[100:])
    assert {"B1", "E8"} <= late and not {"G1", "J4"} & late


def test_f2_pomdp_is_more_predictable_than_mdp_s():
    assert solve_policy(grid("F2"), "pred_action").err_p < solve_policy(grid("F2"), "mdp_s").err_p


def test_firefighter_keys_and_infinite_length():
    sol = solve_policy(grid("F1"), "mdp_s")
    assert "C7:empty" in sol.psi and "C7:full" in sol.psi
    assert len(sol.psi) == 2 * len(grid("F1").open_cells)
    assert sol.expected_moves == float("inf")
    assert sum(sol.visits.values()) == pytest.approx(1 / (1 - 0.99), rel=1e-6)

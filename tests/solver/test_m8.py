"""The paper's M8 observations: action vs state predictability around slippery cells."""

from __future__ import annotations

import pytest

from solver import solve_policy

from ._paper import grid


def test_m8_starts_at_the_junction_given_by_the_config():
    g = grid("M8")
    assert g.start == "B2"
    assert sorted(g.goals) == ["I3", "K1"]
    assert g.slippery == ["C1", "E1", "G1", "I1"]


def test_both_corridors_take_the_same_expected_time():
    """Task-optimal: up and down are tied at B2 (the paper: same average traversal time)."""
    sol = solve_policy(grid("M8"), "mdp_s")
    assert sol.psi["B2"] == ["down", "up"]
    assert sol.expected_moves == pytest.approx(8.0)


def test_action_predictability_is_indifferent_between_up_and_down_at_b2():
    sol = solve_policy(grid("M8"), "pred_action")
    assert sol.psi["B2"] == ["down", "up"]


def test_state_predictability_goes_up_at_b1():
    """Against the observer's prediction (right), to avoid the slippery cells."""
    sol = solve_policy(grid("M8"), "pred_state")
    assert sol.observer_psi["B1"] == ["right"]
    assert sol.psi["B1"] == ["up"]
    assert sol.psi["B2"] == ["up"]
    assert solve_policy(grid("M8"), "pred_action").psi["B1"] == ["right"]


def test_without_slippery_cells_state_and_action_predictability_agree():
    sol_a = solve_policy(grid("M8"), "pred_action", p_slip=0.0)
    sol_s = solve_policy(grid("M8"), "pred_state", p_slip=0.0)
    assert sol_a.psi == sol_s.psi

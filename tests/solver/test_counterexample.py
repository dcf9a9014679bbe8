"""The paper's state-predictability counterexample is refused, never looped on."""

from __future__ import annotations

import numpy as np
import pytest

from solver import IllDefinedProblemError, NotConvergedError
from solver.policies import compute_policy, free_cycles, prediction_reward
from solver.sparse import SparseMDP
from solver.value_iteration import value_iteration


def counterexample(step_reward: float) -> SparseMDP:
    """s0 (index 0), sG (1, terminal); a1: s0 -> s0; a2: 0.9 s0, 0.1 sG."""
    succ = np.array([[[0, 0], [0, 1]], [[1, 1], [1, 1]]], dtype=np.int32)
    prob = np.array([[[1.0, 0.0], [0.9, 0.1]], [[1.0, 0.0], [1.0, 0.0]]])
    reward = np.array([[[step_reward] * 2] * 2, [[0.0] * 2] * 2])
    return SparseMDP(succ, prob, reward, np.array([False, True]), 1.0)


def test_observer_has_a_single_optimal_action():
    # The paper writes r = 1, which makes the observer SSP itself unbounded (see below); with a cost
    # per step a2 is the single optimal action, as its proof says.
    arrays = compute_policy(counterexample(-1.0), "mdp_s", start=0)
    assert arrays.task_psi[0].tolist() == [False, True]


def test_value_iteration_stops_at_once_on_a_fixed_point():
    """Every V(s0) in [-1, 0] is a fixed point here: VI stops at once (at 0 from V0 = 0; the
    Gauss-Seidel first pass may land on -1), so convergence alone cannot reveal the problem."""
    mdp = counterexample(-1.0)
    observer = np.array([[0.0, 1.0], [0.5, 0.5]])
    pomdp = mdp.with_reward(prediction_reward(mdp, observer, "state"))
    assert pomdp.reward[0].tolist() == [[0.0, 0.0], [0.0, -1.0]]
    res = value_iteration(pomdp, eta=1e-6)
    assert -1.0 - 1e-9 <= res.V[0] <= 0.0 and res.sweeps <= 3
    assert free_cycles(pomdp, 0).tolist() == [True, False]


def test_state_predictability_counterexample_is_ill_defined():
    with pytest.raises(IllDefinedProblemError, match="improper"):
        compute_policy(counterexample(-1.0), "pred_state", start=0)


def test_an_improper_support_is_refused_whatever_vi_returned():
    from solver.policies import check_proper

    mdp = counterexample(-1.0)
    with pytest.raises(IllDefinedProblemError, match="never reaches a terminal"):
        check_proper(mdp, np.array([[True, False], [True, True]]), start=0)
    check_proper(mdp, np.array([[True, True], [True, True]]), start=0)


def test_the_paper_mazes_have_no_free_cycles():
    from solver.models import build_model

    from ._paper import grid

    for name in ("M1", "M6", "M8"):
        model = build_model(grid(name))
        arrays = compute_policy(model.mdp, "pred_state", start=model.start_state)
        pomdp = model.mdp.with_reward(prediction_reward(model.mdp, arrays.observer, "state"))
        assert not free_cycles(pomdp, model.start_state).any()


def test_action_predictability_on_the_same_problem_is_proper():
    arrays = compute_policy(counterexample(-1.0), "pred_action", start=0)
    assert arrays.agent_psi[0].tolist() == [False, True]


def test_mixing_with_the_task_reward_makes_it_well_defined():
    arrays = compute_policy(counterexample(-1.0), "pred_state", start=0, mix_lambda=0.5)
    assert arrays.agent_psi[0].tolist() == [False, True]


def test_the_literal_positive_reward_hits_the_sweep_limit():
    with pytest.raises(NotConvergedError):
        value_iteration(counterexample(+1.0), eta=1e-6, max_sweeps=200)

"""Value iteration and policy evaluation: every method against numpy, the math, pymdptoolbox."""

from __future__ import annotations

import contextlib
import io

import numpy as np
import pytest

from solver.errors import NotConvergedError
from solver.sparse import SparseMDP
from solver.value_iteration import (
    METHODS,
    _numpy_value_iteration,
    policy_evaluation,
    q_values,
    value_iteration,
)

ETA = 1e-12
# A residual below eta bounds the error by eta * (expected steps to a terminal), or by
# eta / (1 - gamma); on these small MDPs that stays far below 1e-7.
TOL = 1e-7


def random_mdp(seed: int, *, S: int = 40, A: int = 4, K: int = 3, gamma: float = 1.0) -> SparseMDP:
    """A random MDP with some zero-probability padding; with gamma = 1 every policy is proper."""
    rng = np.random.default_rng(seed)
    succ = rng.integers(0, S, size=(S, A, K)).astype(np.int32)
    prob = rng.dirichlet(np.ones(K), size=(S, A))
    prob[rng.random((S, A, K)) < 0.2] = 0.0
    prob[:, :, 0] += 1e-3
    terminal = np.zeros(S, dtype=bool)
    if gamma >= 1.0:
        terminal[rng.choice(S, size=3, replace=False)] = True
        # At least 10% of each row goes to a terminal, so every policy ends: the SSP is proper.
        succ[:, :, 0] = rng.choice(np.flatnonzero(terminal), size=(S, A))
        prob[:, :, 0] = np.maximum(prob[:, :, 0], 0.1 * prob.sum(axis=2))
    prob /= prob.sum(axis=2, keepdims=True)
    reward = rng.normal(size=(S, A, K))
    return SparseMDP(succ, prob, reward, terminal, gamma)


def chain(n: int) -> SparseMDP:
    """A corridor 0..n-1, goal at 0; actions (toward, away): -0.04 per move, +1 into the goal."""
    s = np.arange(n)
    succ = np.stack([np.maximum(s - 1, 0), np.minimum(s + 1, n - 1)], axis=1)[:, :, None]
    reward = np.where(succ == 0, 1.0, -0.04)
    reward[n - 1, 1, 0] = -1.0  # bump the far wall
    terminal = s == 0
    return SparseMDP(succ.astype(np.int32), np.ones((n, 2, 1)), reward, terminal, 1.0)


MDPS = [random_mdp(seed, gamma=g) for seed in range(4) for g in (0.9, 1.0)]


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("mdp", MDPS, ids=lambda m: f"S{m.n_states}-g{m.gamma}")
def test_every_method_matches_numpy_reference(mdp: SparseMDP, method: str) -> None:
    ref = _numpy_value_iteration(mdp, eta=ETA)
    got = value_iteration(mdp, eta=ETA, method=method)
    np.testing.assert_allclose(got.V, ref.V, atol=TOL, rtol=0)
    np.testing.assert_allclose(got.Q, ref.Q, atol=TOL, rtol=0)
    assert got.residual < ETA


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("mdp", MDPS, ids=lambda m: f"S{m.n_states}-g{m.gamma}")
def test_bellman_residual_below_eta_after_solving(mdp: SparseMDP, method: str) -> None:
    eta = 1e-9
    res = value_iteration(mdp, eta=eta, method=method)
    backup = q_values(mdp, res.V).max(axis=1)
    backup[mdp.terminal] = 0.0
    assert np.max(np.abs(backup - res.V)) < eta
    np.testing.assert_allclose(res.Q, q_values(mdp, res.V), atol=1e-12)


@pytest.mark.parametrize("method", METHODS)
def test_terminals_hold_zero_whatever_their_rows_say(method: str) -> None:
    mdp = random_mdp(7, gamma=1.0)
    # Rewards out of terminals must be ignored: the episode has ended.
    reward = mdp.reward.copy()
    reward[mdp.terminal] = 100.0
    res = value_iteration(mdp.with_reward(reward), eta=ETA, method=method)
    assert np.all(res.V[mdp.terminal] == 0.0)
    assert np.all(res.Q[mdp.terminal] == 0.0)
    np.testing.assert_allclose(res.V, _numpy_value_iteration(mdp, eta=ETA).V, atol=TOL)


def test_empty_terminal_array_means_none() -> None:
    mdp = random_mdp(3, gamma=0.9)
    assert mdp.terminal.size == 0 or not mdp.terminal.any()
    none = SparseMDP(mdp.succ, mdp.prob, mdp.reward, np.zeros(0, dtype=bool), 0.9)
    for method in METHODS:
        np.testing.assert_allclose(
            value_iteration(none, eta=ETA, method=method).V,
            value_iteration(mdp, eta=ETA, method="jacobi").V,
            atol=TOL,
        )


@pytest.mark.parametrize("method", METHODS)
def test_corridor_values_are_exact(method: str) -> None:
    n = 300
    res = value_iteration(chain(n), eta=1e-12, method=method)
    expected = 1.0 - 0.04 * (np.arange(n) - 1)
    expected[0] = 0.0
    np.testing.assert_allclose(res.V, expected, atol=1e-9)


def test_ordered_gauss_seidel_needs_few_sweeps_on_a_corridor() -> None:
    mdp = chain(2000)
    jacobi = value_iteration(mdp, eta=1e-9, method="jacobi")
    auto = value_iteration(mdp, eta=1e-9, method="auto")
    assert jacobi.sweeps >= 2000
    assert auto.sweeps <= 3
    np.testing.assert_allclose(auto.V, jacobi.V, atol=1e-9)


def test_warm_start_from_the_solution_stops_at_once() -> None:
    mdp = random_mdp(5, gamma=1.0)
    solved = value_iteration(mdp, eta=ETA)
    for method in METHODS:
        again = value_iteration(mdp, eta=1e-9, method=method, V0=solved.V)
        assert again.sweeps == 1
        np.testing.assert_allclose(again.V, solved.V, atol=1e-9)


def looping_ssp() -> SparseMDP:
    """gamma = 1, no way out of a +1 self-loop: values grow without bound (an improper problem)."""
    succ = np.array([[[0], [1]], [[1], [0]]], dtype=np.int32)
    reward = np.array([[[1.0], [0.0]], [[0.0], [0.0]]])
    return SparseMDP(succ, np.ones((2, 2, 1)), reward, np.zeros(2, dtype=bool), 1.0)


@pytest.mark.parametrize("method", METHODS)
def test_not_converged_raises_at_max_sweeps(method: str) -> None:
    with pytest.raises(NotConvergedError, match=r"50 sweeps.*residual.*eta.*improper"):
        value_iteration(looping_ssp(), eta=1e-6, max_sweeps=50, method=method)
    stay = np.array([[1.0, 0.0], [0.0, 1.0]])
    with pytest.raises(NotConvergedError, match=r"50 sweeps.*improper"):
        policy_evaluation(looping_ssp(), stay, eta=1e-6, max_sweeps=50, method=method)


def test_not_converged_on_a_slow_discounted_problem_says_so() -> None:
    mdp = random_mdp(1, gamma=0.999)
    with pytest.raises(NotConvergedError, match="3 sweeps"):
        value_iteration(mdp, eta=1e-12, max_sweeps=3, method="jacobi")


def test_diverging_values_raise_not_converged() -> None:
    huge = looping_ssp()
    reward = np.full_like(huge.reward, 1e308)
    with pytest.raises(NotConvergedError, match="non-finite"):
        value_iteration(huge.with_reward(reward), eta=1e-6, max_sweeps=1000, method="jacobi")


def linear_solve(mdp: SparseMDP, policy: np.ndarray) -> np.ndarray:
    """V^pi from (I - gamma P_pi) V = r_pi on non-terminal states, 0 on terminals."""
    S = mdp.n_states
    P = np.zeros((S, S))
    r = np.einsum("sa,sak,sak->s", policy, mdp.prob, mdp.reward)
    for s in range(S):
        for a in range(mdp.n_actions):
            np.add.at(P[s], mdp.succ[s, a], policy[s, a] * mdp.prob[s, a])
    live = ~mdp.terminal if mdp.terminal.size else np.ones(S, dtype=bool)
    V = np.zeros(S)
    M = np.eye(live.sum()) - mdp.gamma * P[np.ix_(live, live)]
    V[live] = np.linalg.solve(M, r[live])
    return V


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("mdp", MDPS, ids=lambda m: f"S{m.n_states}-g{m.gamma}")
def test_policy_evaluation_equals_linear_solve(mdp: SparseMDP, method: str) -> None:
    rng = np.random.default_rng(11)
    policy = rng.random((mdp.n_states, mdp.n_actions))
    policy[rng.random(policy.shape) < 0.4] = 0.0
    policy[np.arange(mdp.n_states), rng.integers(0, mdp.n_actions, mdp.n_states)] += 0.5
    policy /= policy.sum(axis=1, keepdims=True)
    V = policy_evaluation(mdp, policy, eta=ETA, method=method)
    np.testing.assert_allclose(V, linear_solve(mdp, policy), atol=TOL, rtol=0)


def test_policy_evaluation_of_the_greedy_policy_gives_the_optimal_values() -> None:
    mdp = random_mdp(2, gamma=1.0)
    res = value_iteration(mdp, eta=ETA)
    greedy = np.eye(mdp.n_actions)[res.Q.argmax(axis=1)]
    np.testing.assert_allclose(policy_evaluation(mdp, greedy, eta=ETA), res.V, atol=TOL)


def test_bad_arguments_are_refused() -> None:
    mdp = random_mdp(0)
    with pytest.raises(ValueError, match="method"):
        value_iteration(mdp, eta=1e-6, method="newton")
    with pytest.raises(ValueError, match="eta"):
        value_iteration(mdp, eta=0.0)
    bad = SparseMDP(mdp.succ + mdp.n_states, mdp.prob, mdp.reward, mdp.terminal, 1.0)
    with pytest.raises(ValueError, match="outside"):
        value_iteration(bad, eta=1e-6)
    with pytest.raises(ValueError, match="policy has shape"):
        policy_evaluation(mdp, np.ones((2, 2)), eta=1e-6)


# pymdptoolbox's own examples: P is (A, S, S), R is (S, A) expected reward.


def from_toolbox(P: np.ndarray, R: np.ndarray, gamma: float) -> SparseMDP:
    """pymdptoolbox (A, S, S) transitions and (S, A) rewards as a SparseMDP with K = S outcomes."""
    P = np.asarray(P, dtype=np.float64)
    A, S, _ = P.shape
    succ = np.broadcast_to(np.arange(S, dtype=np.int32), (S, A, S)).copy()
    prob = np.ascontiguousarray(P.transpose(1, 0, 2))
    # An expected reward R(s, a) is the reward of every outcome of (s, a).
    reward = np.broadcast_to(np.asarray(R, dtype=np.float64)[:, :, None], (S, A, S)).copy()
    return SparseMDP(succ, prob, reward, np.zeros(0, dtype=bool), gamma)


@pytest.mark.parametrize("example, gamma", [("forest", 0.96), ("forest", 0.9), ("small", 0.9)])
@pytest.mark.parametrize("method", METHODS)
def test_matches_pymdptoolbox_examples(example: str, gamma: float, method: str) -> None:
    pytest.importorskip("mdptoolbox")
    import mdptoolbox.example
    import mdptoolbox.mdp

    P, R = getattr(mdptoolbox.example, example)()
    with contextlib.redirect_stdout(io.StringIO()):
        vi = mdptoolbox.mdp.ValueIteration(P, R, gamma, epsilon=1e-12)
        vi.run()
        # ValueIteration stops on the span of V_k+1 - V_k, which certifies its policy but not its V
        # (forest() stops after 4 sweeps at V = 5.93..., V* = 74.6...). Its exact values come from
        # PolicyIteration (a linear solve), and its own Bellman operator iterated to our stopping
        # rule.
        pi = mdptoolbox.mdp.PolicyIteration(P, R, gamma)
        pi.run()
    V = np.zeros(vi.S)
    for _ in range(100_000):
        _, V_next = vi._bellmanOperator(V)
        done = np.max(np.abs(V_next - V)) < 1e-12
        V = V_next
        if done:
            break
    res = value_iteration(from_toolbox(P, R, gamma), eta=1e-12, method=method)
    assert tuple(res.Q.argmax(axis=1)) == tuple(vi.policy) == tuple(pi.policy)
    np.testing.assert_allclose(res.V, np.array(pi.V), atol=1e-8, rtol=0)
    np.testing.assert_allclose(res.V, V, atol=1e-9, rtol=0)


def test_remembered_sweep_order_changes_speed_not_answers() -> None:
    mdp = random_mdp(12, S=80, gamma=1.0)
    value_iteration(mdp, eta=ETA)  # remembers its value order for these dynamics
    other = mdp.with_reward(-np.abs(mdp.reward))
    fresh = SparseMDP(mdp.succ.copy(), mdp.prob.copy(), other.reward, mdp.terminal, 1.0)
    for method in METHODS:
        np.testing.assert_allclose(
            value_iteration(other, eta=ETA, method=method).V,
            _numpy_value_iteration(fresh, eta=ETA).V,
            atol=TOL,
        )
    policy = np.full((mdp.n_states, mdp.n_actions), 1.0 / mdp.n_actions)
    np.testing.assert_allclose(
        policy_evaluation(other, policy, eta=ETA), linear_solve(fresh, policy), atol=TOL
    )


@pytest.mark.parametrize("method", METHODS)
def test_deterministic_four_action_mdp_matches_reference(method: str) -> None:
    # K = 1 with every probability 1 takes the kernels' no-probability-read path.
    mdp = random_mdp(13, S=60, A=4, K=1, gamma=0.95)
    assert np.all(mdp.prob == 1.0)
    ref = _numpy_value_iteration(mdp, eta=ETA)
    got = value_iteration(mdp, eta=ETA, method=method)
    np.testing.assert_allclose(got.V, ref.V, atol=TOL, rtol=0)
    np.testing.assert_allclose(got.Q, ref.Q, atol=TOL, rtol=0)
    policy = np.full((60, 4), 0.25)
    np.testing.assert_allclose(
        policy_evaluation(mdp, policy, eta=ETA, method=method),
        linear_solve(mdp, policy),
        atol=TOL,
    )

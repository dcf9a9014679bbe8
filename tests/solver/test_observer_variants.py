"""The softmax observer (tau) and the mixed reward (lambda) against a direct dense computation on
small hand-made grids, and their limits: lambda = 1 is pred_action, lambda = 0 the task's policy,
tau -> 0 the paper's (mdp_s) observer."""

from __future__ import annotations

import numpy as np
import pytest

from solver import IllDefinedProblemError, parse_grid, solve_policy
from solver.evaluation import start_value

from ._paper import all_grid_names, config, grid

EPS = 1e-3
MOVES = {"up": (0, 1), "right": (1, 0), "down": (0, -1), "left": (-1, 0)}
ROOM = """\
######
#S~..#
#~..G#
######"""
ROOM2 = """\
#######
#S~~..#
#.#~..#
#~...G#
#######"""
CORRIDOR = """\
######
#S..G#
######"""


class Dense:
    """The maze model written out densely from the rules of docs/solver.md, independently of
    solver.models: T (S, A, S), R (S, A, S), states in the solver's key order."""

    def __init__(self, layout: str, p_slip: float) -> None:
        rows = layout.splitlines()
        H = len(rows)
        char = {(x, H - 1 - i): ch for i, row in enumerate(rows) for x, ch in enumerate(row)}
        cells = [(x, H - 1 - i) for i, row in enumerate(rows) for x, ch in enumerate(row)]
        cells = [c for c in cells if char[c] != "#"]
        self.keys = [f"{chr(ord('A') + x)}{y}" for x, y in cells]
        self.start = next(i for i, c in enumerate(cells) if char[c] == "S")
        self.terminal = np.array([char[c] == "G" for c in cells])
        index = {c: i for i, c in enumerate(cells)}
        S, A = len(cells), len(MOVES)
        self.T, self.R = np.zeros((S, A, S)), np.zeros((S, A, S))
        for s, (x, y) in enumerate(cells):
            for a, (dx, dy) in enumerate(MOVES.values()):
                if self.terminal[s]:
                    self.T[s, a, s] = 1.0
                    continue
                one, two = (x + dx, y + dy), (x + 2 * dx, y + 2 * dy)
                if char[one] == "#":
                    self.T[s, a, s], self.R[s, a, s] = 1.0, -1.0
                    continue
                outcomes = [(one, 1.0)]
                if char[(x, y)] == "~" and char[one] in ".S~" and char.get(two, "#") != "#":
                    outcomes = [(one, 1.0 - p_slip), (two, p_slip)]
                for cell, p in outcomes:
                    t = index[cell]
                    self.T[s, a, t] += p
                    self.R[s, a, t] = 1.0 if char[cell] == "G" else -0.04

    def solve(self, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Synchronous value iteration (gamma = 1) to a residual of 1e-13: V (S,), Q (S, A)."""
        V = np.zeros(len(self.keys))
        for _ in range(200_000):
            Q = np.einsum("sat,sat->sa", self.T, R + V[None, None, :])
            Q[self.terminal] = 0.0
            V_new = Q.max(axis=1)
            if np.max(np.abs(V_new - V)) < 1e-13:
                return V_new, Q
            V = V_new
        raise AssertionError("dense VI did not converge")

    def observer(self, tau: float | None) -> np.ndarray:
        V, Q = self.solve(self.R)
        if tau is None:  # mdp_s: uniform over psi
            psi = Q >= V[:, None] - 2 * EPS
            return psi / psi.sum(axis=1, keepdims=True)
        e = np.exp((Q - Q.max(axis=1, keepdims=True)) / tau)
        return e / e.sum(axis=1, keepdims=True)

    def prediction_reward(self, observer: np.ndarray, target: str) -> np.ndarray:
        """R_pred(s, a, s') = pred(theta | s) - 1, the observer predicting uniformly its argmax."""
        S, A = observer.shape
        if target == "action":
            best = observer >= observer.max(axis=1, keepdims=True) - 1e-9
            pred = best / best.sum(axis=1, keepdims=True)
            R = np.repeat(pred[:, :, None] - 1.0, S, axis=2)
        else:
            belief = np.einsum("sa,sat->st", observer, self.T)
            best = belief >= belief.max(axis=1, keepdims=True) - 1e-9
            pred = best / best.sum(axis=1, keepdims=True)
            R = np.repeat(pred[:, None, :] - 1.0, A, axis=1)
        R[self.terminal] = 0.0
        return R

    def pomdp(self, policy: str, tau: float | None, lam: float | None) -> np.ndarray:
        R = self.prediction_reward(self.observer(tau), policy.removeprefix("pred_"))
        return R if lam is None else lam * R + (1.0 - lam) * self.R

    def err_p(self, agent: np.ndarray, tau: float | None) -> float:
        """-V^agent(start) under the action-prediction reward: (I - P) V = r on live states."""
        R = self.prediction_reward(self.observer(tau), "action")
        live = ~self.terminal
        P = np.einsum("sa,sat->st", agent, self.T)[np.ix_(live, live)]
        r = np.einsum("sa,sat,sat->s", agent, self.T, R)[live]
        V = np.linalg.solve(np.eye(int(live.sum())) - P, r)
        return float(-V[np.flatnonzero(live).tolist().index(self.start)])


# pred_action's observer predicts argmax pi = argmax Q whatever tau; pred_state's belief mixes the
# actions' outcomes, so tau changes its values: the pred_state cases below are ones where the
# solution moves (by 0.15-1.6 in V) when tau is changed by 70%.
CASES = [
    # layout, p_slip, policy, tau, lambda
    (ROOM, 0.5, "pred_action", 0.5, None),
    (ROOM, 0.5, "pred_action", None, 0.5),
    (ROOM, 0.3, "pred_action", 0.05, 0.3),
    (ROOM2, 0.5, "pred_action", 0.5, 0.5),
    (ROOM, 0.5, "pred_state", None, None),
    (ROOM, 0.3, "pred_state", 0.2, None),
    (ROOM, 0.3, "pred_state", 0.2, 0.6),
    (ROOM, 0.5, "pred_state", 1.0, 0.5),
    (ROOM, 0.8, "pred_state", 2.0, 0.5),
    (ROOM2, 0.3, "pred_state", 0.2, 0.8),
    (ROOM2, 0.5, "pred_state", 1.0, 0.8),
    (ROOM2, 0.8, "pred_state", 1.0, 0.5),
    (ROOM2, 0.3, "pred_state", 2.0, 0.5),
    (CORRIDOR, 0.5, "pred_state", 5.0, 0.5),
    (CORRIDOR, 0.5, "pred_action", 5.0, None),
]


@pytest.mark.parametrize("layout,p,policy,tau,lam", CASES)
def test_solver_agrees_with_a_dense_computation(layout, p, policy, tau, lam):
    dense = Dense(layout, p)
    V, Q = dense.solve(dense.pomdp(policy, tau, lam))
    psi = Q >= V[:, None] - 2 * EPS
    psi[dense.terminal] = True
    sol = solve_policy(parse_grid(layout), policy, p_slip=p, softmax_tau=tau, mix_lambda=lam)
    keys = sol.model.state_keys
    assert sorted(keys) == sorted(dense.keys)
    solver_V = dict(zip(keys, sol.arrays.pred_value.V, strict=True))
    for i, k in enumerate(dense.keys):
        assert solver_V[k] == pytest.approx(V[i], abs=1e-6), k
        assert sol.psi[k] == sorted(a for a, ok in zip(MOVES, psi[i], strict=True) if ok), k
    agent = psi / psi.sum(axis=1, keepdims=True)
    assert sol.err_p == pytest.approx(dense.err_p(agent, tau), abs=1e-9)


def test_a_hot_observer_makes_state_predictability_ill_defined():
    """With tau = 5 the observer's softmax is nearly uniform, so in a corridor its likeliest next
    state is the current one (two of four actions bump): bumping is never mispredicted, a free
    self-loop, and with gamma = 1 looping forever beats reaching the goal (assumption A1 fails)."""
    dense = Dense(CORRIDOR, 0.5)
    R = dense.prediction_reward(dense.observer(5.0), "state")
    c1 = dense.keys.index("C1")
    up = list(MOVES).index("up")
    assert dense.T[c1, up, c1] == 1.0 and R[c1, up, c1] == 0.0  # a free self-loop
    with pytest.raises(IllDefinedProblemError):
        solve_policy(parse_grid(CORRIDOR), "pred_state", softmax_tau=5.0)
    # a cold observer predicts the move: the same problem is well defined
    solve_policy(parse_grid(CORRIDOR), "pred_state", softmax_tau=0.1)


MAZES = list(config()["mazes"])


@pytest.mark.parametrize("name", MAZES)
def test_lambda_one_is_pred_action_exactly(name):
    g = grid(name)
    for policy in ("pred_action", "pred_state"):
        plain, one = solve_policy(g, policy), solve_policy(g, policy, mix_lambda=1.0)
        assert one.psi == plain.psi and one.err_p == plain.err_p
        assert np.array_equal(one.arrays.pred_value.V, plain.arrays.pred_value.V)


@pytest.mark.parametrize("name", MAZES)
def test_lambda_zero_is_optimal_for_the_task(name):
    g = grid(name)
    zero = solve_policy(g, "pred_action", mix_lambda=0.0)
    task = zero.arrays.task
    assert zero.psi == zero.observer_psi  # the task's epsilon-optimal sets
    mdp, s0 = zero.model.mdp, zero.model.start_state
    achieved = start_value(mdp, zero.arrays.agent, s0, mdp.reward)
    assert achieved == pytest.approx(task.V[s0], abs=2 * EPS)


@pytest.mark.parametrize("name", all_grid_names())
def test_a_cold_softmax_observer_is_the_mdp_s_observer(name):
    g = grid(name)
    plain, cold = solve_policy(g, "pred_action"), solve_policy(g, "pred_action", softmax_tau=1e-4)
    assert cold.psi == plain.psi
    assert cold.err_p == pytest.approx(plain.err_p, abs=1e-9)
    # and it scores the other policies as the paper's observer does
    for policy in ("mdp_s", "mdp_b:urdl"):
        assert solve_policy(g, policy, softmax_tau=1e-4).err_p == pytest.approx(
            solve_policy(g, policy).err_p, abs=1e-9
        )


@pytest.mark.parametrize("name", ["M1", "M3", "M5"])
def test_a_cold_softmax_observer_on_the_oriented_robot(name):
    entry = config()["mazes"][name]
    g = parse_grid(entry["layout"], kind="oriented", name=name)
    plain, cold = solve_policy(g, "pred_action"), solve_policy(g, "pred_action", softmax_tau=1e-4)
    assert cold.psi == plain.psi and cold.err_p == pytest.approx(plain.err_p, abs=1e-9)

"""Value iteration and policy evaluation on the sparse MDP form: residual stop, NotConvergedError at the sweep limit."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.errors import NotConvergedError
from solver.sparse import SparseMDP

METHODS: tuple[str, ...] = ("auto", "jacobi", "gauss_seidel")


@dataclass(frozen=True)
class ValueResult:
    """V (S,) optimal values, Q (S, A) action values, sweeps done, residual max|V_k+1 - V_k| of the last sweep."""

    V: np.ndarray
    Q: np.ndarray
    sweeps: int
    residual: float


def _terminal_mask(mdp: SparseMDP) -> np.ndarray:
    term = np.asarray(mdp.terminal, dtype=bool)
    if term.size == 0:
        return np.zeros(mdp.n_states, dtype=bool)
    return term


def q_values(mdp: SparseMDP, V: np.ndarray) -> np.ndarray:
    """Q (S, A) = sum_k prob * (reward + gamma * V[succ]); terminal rows are 0."""
    Q = np.einsum("sak,sak->sa", mdp.prob, mdp.reward + mdp.gamma * V[mdp.succ])
    Q[_terminal_mask(mdp)] = 0.0
    return Q


def _not_converged(what: str, sweeps: int, residual: float, eta: float, mdp: SparseMDP) -> NotConvergedError:
    hint = (
        " With gamma = 1 (an SSP) this usually means some policy never reaches a terminal state"
        " (improper policies), so values diverge or cycle."
        if mdp.gamma >= 1.0
        else ""
    )
    return NotConvergedError(
        f"{what} did not converge: {sweeps} sweeps done, residual {residual:.3g} still >= eta {eta:.3g}.{hint}"
    )


def value_iteration(
    mdp: SparseMDP,
    *,
    eta: float,
    max_sweeps: int = 1_000_000,
    method: str = "auto",
    V0: np.ndarray | None = None,
) -> ValueResult:
    """Bellman optimality backups until max|V_k+1 - V_k| < eta; terminals fixed at 0. Raises NotConvergedError."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; expected one of {METHODS}")
    term = _terminal_mask(mdp)
    V = np.zeros(mdp.n_states) if V0 is None else np.array(V0, dtype=np.float64)
    V[term] = 0.0
    residual = np.inf
    for sweep in range(1, max_sweeps + 1):
        V_new = q_values(mdp, V).max(axis=1)
        V_new[term] = 0.0
        residual = float(np.max(np.abs(V_new - V))) if V.size else 0.0
        V = V_new
        if residual < eta:
            return ValueResult(V, q_values(mdp, V), sweep, residual)
    raise _not_converged("value iteration", max_sweeps, residual, eta, mdp)


def policy_evaluation(
    mdp: SparseMDP,
    policy: np.ndarray,
    *,
    eta: float,
    max_sweeps: int = 1_000_000,
    method: str = "auto",
) -> np.ndarray:
    """V^pi (S,) of a policy (S, A) of action probabilities, by sweeps until residual < eta."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; expected one of {METHODS}")
    term = _terminal_mask(mdp)
    pi = np.asarray(policy, dtype=np.float64)
    V = np.zeros(mdp.n_states)
    residual = np.inf
    for _ in range(max_sweeps):
        V_new = np.einsum("sa,sa->s", pi, q_values(mdp, V))
        V_new[term] = 0.0
        residual = float(np.max(np.abs(V_new - V))) if V.size else 0.0
        V = V_new
        if residual < eta:
            return V
    raise _not_converged("policy evaluation", max_sweeps, residual, eta, mdp)

"""The model's numbers over a trajectory of a fixed number of moves: what a firefighter trial
shows (the domain has no terminal, so a trial lasts study.firefighter_moves moves).

The solver's err_p of a firefighter policy is discounted and over an infinite horizon (gamma =
0.99: about 100 moves); a participant predicts exactly `moves` steps, so the analysis compares
their errors with the expected errors over those steps, undiscounted:
Err_p(T) = sum_{t < T} sum_s d_t(s) cell_error(s), with d_0 the start and d_{t+1} = d_t P_pi.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver import PolicySolution


@dataclass(frozen=True)
class HorizonStats:
    """Expected errors over steps 0..moves-1 and the expected visits of each state at those steps
    (state key -> visits; they sum to `moves`)."""

    moves: int
    err_p: float
    visits: dict[str, float]


def horizon_stats(sol: PolicySolution, moves: int) -> HorizonStats:
    """Forward propagation of the state distribution under the policy, `moves` steps (exact)."""
    mdp, policy = sol.model.mdp, sol.arrays.agent  # succ/prob (S, A, K), policy (S, A)
    keys = sol.model.state_keys
    cell_error = np.array([sol.cell_error[k] for k in keys])
    d = np.zeros(mdp.n_states)
    d[sol.model.start_state] = 1.0
    visits = np.zeros(mdp.n_states)
    err = 0.0
    flow = policy[:, :, None] * mdp.prob  # (S, A, K): P(a, outcome k | s)
    for _ in range(moves):
        visits += d
        err += float(d @ cell_error)
        nxt = np.zeros(mdp.n_states)
        np.add.at(nxt, mdp.succ, d[:, None, None] * flow)
        d = nxt
    return HorizonStats(moves, err, {k: float(visits[i]) for i, k in enumerate(keys)})

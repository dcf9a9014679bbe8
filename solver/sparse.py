"""The sparse MDP form every solver routine takes: successor index arrays, one row per
(state, action)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ACTIONS: tuple[str, ...] = ("up", "right", "down", "left")
"""Action index order of the maze and firefighter models (letters u, r, d, l in mdp_b orders)."""
ACTION_LETTERS = "urdl"

ORIENTED_ACTIONS: tuple[str, ...] = ("forward", "turn_left", "turn_right")
"""Action index order of the oriented robot's model (letters f, l, r in mdp_b orders)."""
ORIENTED_LETTERS = "flr"


@dataclass(frozen=True)
class SparseMDP:
    """A finite MDP with at most K outcomes per (state, action).

    succ:     int32   (S, A, K)  successor state indices (padding entries repeat a valid index)
    prob:     float64 (S, A, K)  outcome probabilities, each (s, a) row sums to 1 (padding has 0)
    reward:   float64 (S, A, K)  reward R(s, a, s') of each outcome
    terminal: bool    (S,)       absorbing states with value 0 (empty array = none)
    gamma:    float              discount factor in (0, 1]; 1 means an SSP
    """

    succ: np.ndarray
    prob: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray
    gamma: float

    @property
    def n_states(self) -> int:
        return int(self.succ.shape[0])

    @property
    def n_actions(self) -> int:
        return int(self.succ.shape[1])

    def with_reward(self, reward: np.ndarray, gamma: float | None = None) -> SparseMDP:
        """Same dynamics, another reward (S, A, K): how the pOAMDP reuses the observer's model."""
        return SparseMDP(
            self.succ, self.prob, reward, self.terminal, self.gamma if gamma is None else gamma
        )

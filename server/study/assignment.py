"""The randomisation of one session, all of it drawn from one numpy Generator seeded by `seed`.

Pure functions (no database): the store counts the sessions per policy order, then calls `plan`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from solver import PolicySolution


@dataclass(frozen=True)
class TrialPlan:
    phase: str  # practice | test
    block: int  # 0 = practice, then 1..n_blocks
    maze_position: int
    maze: str
    policy: str  # the block's policy name (mdp_b, not mdp_b:urdl)
    bias_order: str | None
    robot_color: str
    cells: list[str]
    actions: list[str]


@dataclass(frozen=True)
class AssignmentPlan:
    seed: int
    order_index: int
    policy_order: list[str]
    maze_orders: list[list[str]]
    robot_colors: list[str]
    trials: list[TrialPlan]


def least_used(counts: Sequence[int], rng: np.random.Generator) -> int:
    """Index of a least-used policy order; ties broken at random."""
    low = min(counts)
    ties = [i for i, c in enumerate(counts) if c == low]
    return int(ties[rng.integers(len(ties))])


def maze_order(
    mazes: Sequence[str], fixed_positions: Mapping[str, int], rng: np.random.Generator
) -> list[str]:
    """A shuffle of `mazes` with each maze of fixed_positions at its 1-based position."""
    free = [m for m in mazes if m not in fixed_positions]
    free = [free[i] for i in rng.permutation(len(free))]
    out: list[str | None] = [None] * len(mazes)
    for maze, pos in fixed_positions.items():
        out[pos - 1] = maze
    it = iter(free)
    return [m if m is not None else next(it) for m in out]


def bias_orders_for_block(
    orders: Sequence[str], n: int, sampling: str, rng: np.random.Generator
) -> list[str]:
    """One mdp_b ordering per trajectory of a block: i.i.d. uniform, or balanced (each ordering used
    floor(n/k) or ceil(n/k) times, in a random sequence: the paper's "controlled" randomisation)."""
    if sampling == "uniform":
        return [orders[int(i)] for i in rng.integers(len(orders), size=n)]
    k = len(orders)
    # One full round of every ordering per k trajectories would repeat a pattern; instead pick which
    # orderings fill the last, partial round at random, then shuffle the whole block.
    extra = [orders[int(i)] for i in rng.permutation(k)[: n % k]] if n % k else []
    pool = [orders[i % k] for i in range(k * (n // k))] + extra
    return [pool[i] for i in rng.permutation(len(pool))]


def plan(
    *,
    seed: int,
    order_counts: Sequence[int],
    policy_orders: Sequence[Sequence[str]],
    test_mazes: Sequence[str],
    fixed_positions: Mapping[str, int],
    robot_colors: Sequence[str],
    shuffle_colors: bool,
    bias_orders: Sequence[str],
    bias_sampling: str,
    solutions: Mapping[tuple[str, str], PolicySolution],
    max_moves: int,
    practice: tuple[str, str, int, str] | None,  # (maze, policy key, max moves, color)
) -> AssignmentPlan:
    """Draw the whole session: policy order, maze orders, colors, bias orders, every trajectory."""
    rng = np.random.default_rng(seed)
    order_index = least_used(order_counts, rng)
    policy_order = list(policy_orders[order_index])
    n_blocks = len(policy_order)
    colors = list(robot_colors)
    if shuffle_colors:
        colors = [colors[i] for i in rng.permutation(len(colors))]
    colors = colors[:n_blocks]

    trials: list[TrialPlan] = []
    if practice is not None:
        maze, key, moves, color = practice
        traj = solutions[(maze, key)].sample(rng, max_moves=moves)
        trials.append(
            TrialPlan(
                "practice",
                0,
                0,
                maze,
                key.split(":")[0],
                None,
                color,
                list(traj.cells),
                list(traj.actions),
            )
        )
    maze_orders: list[list[str]] = []
    for b, policy in enumerate(policy_order, start=1):
        order = maze_order(test_mazes, fixed_positions, rng)
        maze_orders.append(order)
        biases: list[str | None] = [None] * len(order)
        if policy == "mdp_b":
            biases = list(bias_orders_for_block(bias_orders, len(order), bias_sampling, rng))
        for pos, (maze, bias) in enumerate(zip(order, biases, strict=True)):
            key = f"mdp_b:{bias}" if bias else policy
            # The bias ordering is drawn above, before its trajectory is sampled.
            traj = solutions[(maze, key)].sample(rng, max_moves=max_moves)
            trials.append(
                TrialPlan(
                    "test",
                    b,
                    pos,
                    maze,
                    policy,
                    bias,
                    colors[b - 1],
                    list(traj.cells),
                    list(traj.actions),
                )
            )
    return AssignmentPlan(seed, order_index, policy_order, maze_orders, colors, trials)

"""The randomisation of one session, all of it drawn from one numpy Generator seeded by `seed`.

Pure functions (no database): entry counts the sessions per arm (and Latin row), then calls `plan`;
the design's rules are in server/study/design.py.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from server.study.design import (
    Arm,
    latin_maze_order,
    latin_rows,
    least_used,
    maze_order,
    pick_arm,
)
from solver import PolicySolution

__all__ = [
    "AssignmentPlan",
    "TrialPlan",
    "bias_orders_for_block",
    "least_used",
    "maze_order",
    "plan",
]


@dataclass(frozen=True)
class TrialPlan:
    phase: str  # practice | test
    block: int  # 0 = practice, then 1..n_blocks
    maze_position: int
    maze: str
    policy: str  # the block's condition name (mdp_b, not mdp_b:urdl)
    bias_order: str | None
    robot_color: str
    cells: list[str]
    actions: list[str]
    states: list[str] | None = None  # state keys ("C3:full", "C3:N") where the task has them


@dataclass(frozen=True)
class AssignmentPlan:
    seed: int
    order_index: int
    policy_order: list[str]
    maze_orders: list[list[str]]
    robot_colors: list[str]
    trials: list[TrialPlan]
    latin_row: int | None = None  # maze_order = "latin": the session's row of the square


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


def _states(sol: PolicySolution, traj_states: Sequence[str]) -> list[str] | None:
    """The trajectory's state keys where the task has more than the cell (tank, heading)."""
    return list(traj_states) if sol.grid.kind != "maze" else None


def plan(
    *,
    seed: int,
    order_counts: Sequence[int],
    policy_orders: Sequence[Sequence[str]],
    test_mazes: Sequence[str],
    fixed_positions: Mapping[str, int],
    robot_colors: Sequence[str],
    shuffle_colors: bool,
    bias_orders: Mapping[str, Sequence[str]] | Sequence[str],
    bias_sampling: str,
    solutions: Mapping[tuple[str, str], PolicySolution],
    max_moves: int,
    practice: tuple[str, str, int, str] | None,  # (maze, policy key, max moves, color)
    arm_groups: Sequence[int] | None = None,
    maze_order_mode: str = "shuffle",
    latin_counts: Sequence[Sequence[int]] | None = None,
    one_robot: bool = False,
) -> AssignmentPlan:
    """Draw the whole session: its arm (one condition per block), maze orders, colors, bias
    orders, every trajectory.

    policy_orders: the design's arms, order_counts their sessions so far; arm_groups: the group
    of each arm (None: one group, the within design); bias_orders: the mdp_b orderings of each
    mdp_b condition (a plain list: those of the condition "mdp_b"); maze_order_mode: shuffle,
    fixed or latin, with latin_counts[arm][row] the sessions of each arm on each row of the
    square; one_robot: the same robot color in every block (between)."""
    rng = np.random.default_rng(seed)
    groups = list(arm_groups) if arm_groups is not None else [0] * len(policy_orders)
    arms = [Arm(g, tuple(o)) for g, o in zip(groups, policy_orders, strict=True)]
    order_index = pick_arm(arms, order_counts, rng)
    policy_order = list(policy_orders[order_index])
    n_blocks = len(policy_order)
    orderings = bias_orders if isinstance(bias_orders, Mapping) else {"mdp_b": bias_orders}
    colors = list(robot_colors)
    if shuffle_colors:
        colors = [colors[i] for i in rng.permutation(len(colors))]
    colors = [colors[0]] * n_blocks if one_robot else colors[:n_blocks]
    latin_row: int | None = None
    if maze_order_mode == "latin":
        n_rows = latin_rows(test_mazes, fixed_positions)
        counts = list(latin_counts[order_index]) if latin_counts else []
        latin_row = least_used((counts + [0] * n_rows)[:n_rows], rng)

    trials: list[TrialPlan] = []
    if practice is not None:
        maze, key, moves, color = practice
        sol = solutions[(maze, key)]
        traj = sol.sample(rng, max_moves=moves)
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
                _states(sol, traj.states),
            )
        )
    maze_orders: list[list[str]] = []
    for b, policy in enumerate(policy_order, start=1):
        if maze_order_mode == "fixed":
            order = list(test_mazes)
        elif latin_row is not None:
            # Block b takes the next row: a session's blocks never repeat an order (up to the
            # square's size), and over the sessions of an arm every condition meets every row
            # equally often.
            order = latin_maze_order(test_mazes, fixed_positions, latin_row + b - 1)
        else:
            order = maze_order(test_mazes, fixed_positions, rng)
        maze_orders.append(order)
        biases: list[str | None] = [None] * len(order)
        if orderings.get(policy):
            biases = list(bias_orders_for_block(orderings[policy], len(order), bias_sampling, rng))
        for pos, (maze, bias) in enumerate(zip(order, biases, strict=True)):
            key = f"{policy}:{bias}" if bias else policy
            # The bias ordering is drawn above, before its trajectory is sampled.
            sol = solutions[(maze, key)]
            traj = sol.sample(rng, max_moves=max_moves)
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
                    _states(sol, traj.states),
                )
            )
    return AssignmentPlan(
        seed, order_index, policy_order, maze_orders, colors, trials, latin_row=latin_row
    )

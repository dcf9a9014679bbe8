"""Benchmark maze families built straight into SparseMDP: random rooms, perfect (backtracker) mazes.

The maze SSP (gamma = 1): -0.04 per move, -1 for bumping a wall (the agent stays), +1 on reaching
the goal (terminal, 0 after). In a slippery cell a move goes 2 cells with probability p_slip when
the cell beyond is open and the first is not the goal, else 1 cell. Grids are bool arrays, row 0
on top, actions in solver.sparse.ACTIONS order (up, right, down, left). Built here rather than
through solver.models so that the benchmark does not depend on the layout parser.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from solver.sparse import SparseMDP

STEP = -0.04
BUMP = -1.0
GOAL = 1.0
MOVES = np.array([(-1, 0), (0, 1), (1, 0), (0, -1)])  # up, right, down, left (row, col)


@dataclass(frozen=True)
class Maze:
    """open, slippery, goal: bool (side, side); the border is wall."""

    open: np.ndarray
    slippery: np.ndarray
    goal: np.ndarray


def random_rooms(
    side: int, rng: np.random.Generator, *, wall_frac: float = 0.3, slip_frac: float = 0.2
) -> Maze:
    """Independent walls (wall_frac), cut to the largest 4-connected component; some slippery."""
    open_ = rng.random((side, side)) >= wall_frac
    open_[0, :] = open_[-1, :] = open_[:, 0] = open_[:, -1] = False
    labels, _ = ndimage.label(open_)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    open_ = labels == int(np.argmax(sizes))
    # Every kept cell reaches the goal, so the SSP is proper from everywhere.
    cells = np.flatnonzero(open_)
    r, c = np.unravel_index(cells, open_.shape)
    goal = np.zeros_like(open_)
    goal.flat[cells[np.argmax(r + c)]] = True
    slippery = open_ & ~goal & (rng.random((side, side)) < slip_frac)
    return Maze(open_, slippery, goal)


def perfect_maze(side: int, rng: np.random.Generator) -> Maze:
    """Recursive-backtracker spanning tree on the odd cells; deterministic, goal at the top left."""
    n = (side - 1) // 2
    open_ = np.zeros((side, side), dtype=bool)
    visited = np.zeros((n, n), dtype=bool)
    stack = [(0, 0)]
    visited[0, 0] = True
    open_[1, 1] = True
    dirs = ((-1, 0), (0, 1), (1, 0), (0, -1))
    while stack:
        i, j = stack[-1]
        options = [
            (i + di, j + dj)
            for di, dj in dirs
            if 0 <= i + di < n and 0 <= j + dj < n and not visited[i + di, j + dj]
        ]
        if not options:
            stack.pop()
            continue
        ni, nj = options[int(rng.integers(len(options)))]
        visited[ni, nj] = True
        open_[2 * ni + 1, 2 * nj + 1] = True
        open_[i + ni + 1, j + nj + 1] = True
        stack.append((ni, nj))
    goal = np.zeros_like(open_)
    goal[1, 1] = True
    return Maze(open_, np.zeros_like(open_), goal)


def maze_mdp(maze: Maze, *, p_slip: float = 0.5) -> SparseMDP:
    """The maze SSP as a SparseMDP over the open cells, row-major; K = 2 if any is slippery."""
    side = maze.open.shape[1]
    cells = np.flatnonzero(maze.open)
    S = cells.size
    index = np.full(maze.open.size, -1, dtype=np.int64)
    index[cells] = np.arange(S)
    flat_open = maze.open.ravel()
    flat_goal = maze.goal.ravel()
    slip = maze.slippery.ravel()[cells]
    is_goal = flat_goal[cells]
    K = 2 if slip.any() else 1
    succ = np.empty((S, 4, K), dtype=np.int32)
    prob = np.zeros((S, 4, K))
    reward = np.zeros((S, 4, K))
    own = np.arange(S, dtype=np.int32)
    for a, (dr, dc) in enumerate(MOVES):
        step = dr * side + dc
        t1 = cells + step
        ok1 = flat_open[t1]
        # The border is wall, so an open t1 is interior and t2 = t1 + step stays on the grid.
        t2 = np.where(ok1, t1 + step, t1)
        two = slip & ok1 & ~flat_goal[t1] & flat_open[t2]
        first = np.where(ok1, index[t1], own)
        succ[:, a, 0] = first
        reward[:, a, 0] = np.where(ok1, np.where(flat_goal[t1], GOAL, STEP), BUMP)
        prob[:, a, 0] = np.where(two, 1.0 - p_slip, 1.0)
        if K == 2:
            succ[:, a, 1] = np.where(two, index[t2], first)
            reward[:, a, 1] = np.where(two, np.where(flat_goal[t2], GOAL, STEP), 0.0)
            prob[:, a, 1] = np.where(two, p_slip, 0.0)
    succ[is_goal] = own[is_goal, None, None]
    prob[is_goal] = 0.0
    prob[is_goal, :, 0] = 1.0
    reward[is_goal] = 0.0
    return SparseMDP(succ, prob, reward, is_goal.copy(), 1.0)


FAMILIES = {"rooms": random_rooms, "perfect": perfect_maze}


def family_mdp(family: str, side: int, seed: int = 0) -> SparseMDP:
    """One benchmark instance: FAMILIES[family] at this side, seeded, as a SparseMDP."""
    return maze_mdp(FAMILIES[family](side, np.random.default_rng(seed)))

"""Maze SSP, firefighter MDP and oriented maze SSP -> sparse transition model (successor arrays).

Rewards (one case applies per outcome, see docs/solver.md): a move costs -0.04; hitting a wall costs
-1 and the agent stays (no move cost on top: it did not move); the move that enters a terminal cell
(maze) or a fire with a full tank (firefighter) earns +1 instead of the move cost; terminals are
absorbing with reward 0.  Slippery cell: with probability p_slip the move goes 2 cells, when the
cell passed over is a plain free cell (not a goal, fire or water, where the move stops) and the
second cell is not a wall; otherwise 1 cell.

Oriented robot (the paper's Discussion): state = (cell, heading N/E/S/W), actions forward,
turn_left, turn_right; the reward is unchanged, so every action costs the move cost (a turn too);
forward moves like the maze's move in the heading's direction (bump, goal, slip alike); a turn keeps
the cell, turns the heading by 90 degrees and never slips.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.grid import FIRE, GOAL, HEADINGS, SLIPPERY, WALL, WATER, Grid, cell_name
from solver.sparse import (
    ACTION_LETTERS,
    ACTIONS,
    ORIENTED_ACTIONS,
    ORIENTED_LETTERS,
    SparseMDP,
)

MOVE_REWARD = -0.04
WALL_REWARD = -1.0
GOAL_REWARD = 1.0
FIRE_REWARD = 1.0
MAZE_GAMMA = 1.0
FIREFIGHTER_GAMMA = 0.99

# Action names and mdp_b order letters of each grid kind, in the index order of the model's arrays
KIND_ACTIONS: dict[str, tuple[str, ...]] = {
    "maze": ACTIONS,
    "firefighter": ACTIONS,
    "oriented": ORIENTED_ACTIONS,
}
KIND_LETTERS: dict[str, str] = {
    "maze": ACTION_LETTERS,
    "firefighter": ACTION_LETTERS,
    "oriented": ORIENTED_LETTERS,
}
FORWARD, TURN_LEFT, TURN_RIGHT = 0, 1, 2
assert ORIENTED_ACTIONS[FORWARD] == "forward" and ORIENTED_ACTIONS[TURN_RIGHT] == "turn_right"

# (dx, dy) per action index of ACTIONS; y grows upwards (row 0 at the bottom, as the paper).
# Also the forward move of each heading of HEADINGS (N E S W), index for index.
MOVES: tuple[tuple[int, int], ...] = ((0, 1), (1, 0), (0, -1), (-1, 0))
assert ACTIONS == ("up", "right", "down", "left") and HEADINGS == "NESW"


@dataclass(frozen=True, eq=False)
class GridModel:
    """A grid's sparse MDP plus the maps between states and paper cell names.

    mdp:         SparseMDP over S states (mazes: one per non-wall cell; firefighter: cell x tank;
                 oriented: cell x heading, s = 4 * cell + heading index in N E S W)
    cell_xy:     int (C, 2)  (x, y) of each non-wall cell, reading order
    state_cell:  int (S,)    cell index of each state
    state_full:  bool (S,)   tank full (firefighter); all False otherwise
    state_keys:  list[str]   "C3" (maze), "C3:empty" / "C3:full" (firefighter) or "C3:N" / "C3:E" /
                             "C3:S" / "C3:W" (oriented), index = state
    start_state: int         state the agent starts in (firefighter: empty tank; oriented: the
                             grid's start_heading)
    hits_wall:   bool (S, A) the action's first cell is a wall (the agent stays, reward -1)
    actions:     tuple[str]  action names in the index order of A (ACTIONS, or ORIENTED_ACTIONS)
    letters:     str         one letter per action, the alphabet of mdp_b orders ("urdl", "flr")
    state_heading: int (S,)  heading index (0..3 = N E S W) of each state (oriented; else None)
    """

    grid: Grid
    mdp: SparseMDP
    cell_xy: np.ndarray
    state_cell: np.ndarray
    state_full: np.ndarray
    state_keys: list[str]
    start_state: int
    hits_wall: np.ndarray
    p_slip: float
    actions: tuple[str, ...] = ACTIONS
    letters: str = ACTION_LETTERS
    state_heading: np.ndarray | None = None

    @property
    def cell_names(self) -> list[str]:
        """Non-wall cell names, cell-index order."""
        return [cell_name(int(x), int(y)) for x, y in self.cell_xy]

    def state_index(self, key: str) -> int:
        """State index of a key "C3", "C3:full" or "C3:N"."""
        return self.state_keys.index(key)


def build_model(grid: Grid, *, p_slip: float = 0.5, gamma: float | None = None) -> GridModel:
    """The paper's model of a grid: maze SSP (gamma 1), firefighter MDP (gamma 0.99) or oriented
    maze SSP (gamma 1) by default."""
    if not 0.0 <= p_slip <= 1.0:
        raise ValueError(f"p_slip must be in [0, 1], got {p_slip}")
    if gamma is None:
        gamma = FIREFIGHTER_GAMMA if grid.kind == "firefighter" else MAZE_GAMMA
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must be in (0, 1], got {gamma}")
    if grid.kind == "firefighter" and gamma >= 1.0:
        raise ValueError("a firefighter grid has no terminal state: gamma must be < 1")

    H, W = grid.height, grid.width
    # chars[y, x] with y = 0 at the bottom
    chars = np.array([list(row) for row in reversed(grid.rows)], dtype="<U1")
    top_first = np.array([list(row) for row in grid.rows], dtype="<U1")
    ii, xs = np.nonzero(top_first != WALL)  # reading order
    ys = H - 1 - ii
    C = xs.size
    cell_of = np.full((H, W), -1, dtype=np.int64)
    cell_of[ys, xs] = np.arange(C)
    here = chars[ys, xs]
    slippery = here == SLIPPERY
    plain = (chars != WALL) & (chars != GOAL) & (chars != FIRE) & (chars != WATER)
    K = 2 if slippery.any() and p_slip > 0.0 else 1

    A = len(MOVES)
    dest1 = np.empty((C, A), dtype=np.int64)
    dest2 = np.empty((C, A), dtype=np.int64)
    p2 = np.zeros((C, A))
    wall1 = np.empty((C, A), dtype=bool)
    for a, (dx, dy) in enumerate(MOVES):
        x1, y1 = xs + dx, ys + dy  # in range: the border is all walls, so open cells are interior
        w1 = chars[y1, x1] == WALL
        wall1[:, a] = w1
        dest1[:, a] = np.where(w1, np.arange(C), cell_of[y1, x1])
        x2 = np.clip(x1 + dx, 0, W - 1)
        y2 = np.clip(y1 + dy, 0, H - 1)
        can_slide = slippery & ~w1 & plain[y1, x1] & (chars[y2, x2] != WALL)
        dest2[:, a] = np.where(can_slide, cell_of[y2, x2], dest1[:, a])
        p2[:, a] = np.where(can_slide, p_slip, 0.0)

    if grid.kind == "maze":
        terminal = here == GOAL
        succ = np.stack([dest1, dest2], axis=2)[:, :, :K]
        prob = np.stack([1.0 - p2, p2], axis=2)[:, :, :K]
        dest_goal = terminal[succ]
        reward = np.where(dest_goal, GOAL_REWARD, MOVE_REWARD)
        reward = np.where(wall1[:, :, None], WALL_REWARD, reward)
        succ[terminal] = np.arange(C)[terminal, None, None]
        prob[terminal] = 0.0
        prob[terminal, :, 0] = 1.0
        reward[terminal] = 0.0
        state_cell = np.arange(C)
        state_full = np.zeros(C, dtype=bool)
        keys = [cell_name(int(x), int(y)) for x, y in zip(xs, ys, strict=True)]
        hits = wall1
        start_cell = _cell_index(grid, cell_of, grid.start)
        start_state = start_cell
    elif grid.kind == "oriented":
        return _oriented_model(
            grid, here, dest1, dest2, p2, wall1, cell_of, xs, ys, K, gamma, p_slip
        )
    else:
        terminal = np.zeros(2 * C, dtype=bool)
        is_fire, is_water = here == FIRE, here == WATER
        cells = np.stack([dest1, dest2], axis=2)[:, :, :K]  # (C, A, K)
        cprob = np.stack([1.0 - p2, p2], axis=2)[:, :, :K]
        # state s = 2 * cell + full
        succ = np.empty((2 * C, A, K), dtype=np.int64)
        reward = np.empty((2 * C, A, K))
        prob = np.empty((2 * C, A, K))
        for full in (0, 1):
            rows = np.arange(C) * 2 + full
            moved = ~wall1[:, :, None] & np.ones(K, dtype=bool)
            new_full = np.where(
                is_fire[cells] & moved, 0, np.where(is_water[cells] & moved, 1, full)
            )
            succ[rows] = cells * 2 + new_full
            prob[rows] = cprob
            r = np.where(is_fire[cells] & moved & bool(full), FIRE_REWARD, MOVE_REWARD)
            reward[rows] = np.where(wall1[:, :, None], WALL_REWARD, r)
        state_cell = np.repeat(np.arange(C), 2)
        state_full = np.tile(np.array([False, True]), C)
        keys = [
            f"{cell_name(int(xs[c]), int(ys[c]))}:{'full' if f else 'empty'}"
            for c in range(C)
            for f in (False, True)
        ]
        hits = np.repeat(wall1, 2, axis=0)
        start_state = 2 * _cell_index(grid, cell_of, grid.start)  # the tank starts empty
    mdp = SparseMDP(
        succ=np.ascontiguousarray(succ, dtype=np.int32),
        prob=np.ascontiguousarray(prob, dtype=np.float64),
        reward=np.ascontiguousarray(reward, dtype=np.float64),
        terminal=np.ascontiguousarray(terminal, dtype=bool),
        gamma=float(gamma),
    )
    return GridModel(
        grid=grid,
        mdp=mdp,
        cell_xy=np.stack([xs, ys], axis=1),
        state_cell=state_cell,
        state_full=state_full,
        state_keys=keys,
        start_state=int(start_state),
        hits_wall=hits,
        p_slip=float(p_slip),
    )


def _oriented_model(
    grid: Grid,
    here: np.ndarray,
    dest1: np.ndarray,
    dest2: np.ndarray,
    p2: np.ndarray,
    wall1: np.ndarray,
    cell_of: np.ndarray,
    xs: np.ndarray,
    ys: np.ndarray,
    K: int,
    gamma: float,
    p_slip: float,
) -> GridModel:
    """The oriented maze from the maze's per-direction moves (C, 4): state s = 4 * cell + heading.

    forward = the maze's move in the heading's direction (its outcomes, bumps, slides and rewards),
    the heading kept; turn_left / turn_right = one outcome, same cell, heading -1 / +1 (mod 4),
    reward MOVE_REWARD. Goal cells are terminal whatever the heading.
    """
    C = xs.size
    S, A, H = 4 * C, len(ORIENTED_ACTIONS), len(HEADINGS)
    cell = np.repeat(np.arange(C), H)  # (S,)
    head = np.tile(np.arange(H), C)  # (S,)
    goal_cell = here == GOAL
    terminal = goal_cell[cell]
    succ = np.empty((S, A, K), dtype=np.int64)
    prob = np.zeros((S, A, K))
    reward = np.full((S, A, K), MOVE_REWARD)
    # forward: outcome k of the maze's move in direction `head`
    fwd_cells = np.stack([dest1[cell, head], dest2[cell, head]], axis=1)[:, :K]  # (S, K)
    fwd_prob = np.stack([1.0 - p2[cell, head], p2[cell, head]], axis=1)[:, :K]
    bump = wall1[cell, head]
    succ[:, FORWARD] = fwd_cells * H + head[:, None]
    prob[:, FORWARD] = fwd_prob
    reward[:, FORWARD] = np.where(goal_cell[fwd_cells], GOAL_REWARD, MOVE_REWARD)
    reward[bump, FORWARD] = WALL_REWARD
    for a, turn in ((TURN_LEFT, -1), (TURN_RIGHT, 1)):
        succ[:, a] = (cell * H + (head + turn) % H)[:, None]  # padding repeats the one outcome
        prob[:, a, 0] = 1.0
    succ[terminal] = np.flatnonzero(terminal)[:, None, None]
    prob[terminal] = 0.0
    prob[terminal, :, 0] = 1.0
    reward[terminal] = 0.0
    hits = np.zeros((S, A), dtype=bool)
    hits[:, FORWARD] = bump
    names = [cell_name(int(x), int(y)) for x, y in zip(xs, ys, strict=True)]
    keys = [f"{n}:{h}" for n in names for h in HEADINGS]
    start_state = H * _cell_index(grid, cell_of, grid.start) + HEADINGS.index(grid.start_heading)
    mdp = SparseMDP(
        succ=np.ascontiguousarray(succ, dtype=np.int32),
        prob=np.ascontiguousarray(prob, dtype=np.float64),
        reward=np.ascontiguousarray(reward, dtype=np.float64),
        terminal=np.ascontiguousarray(terminal, dtype=bool),
        gamma=float(gamma),
    )
    return GridModel(
        grid=grid,
        mdp=mdp,
        cell_xy=np.stack([xs, ys], axis=1),
        state_cell=cell,
        state_full=np.zeros(S, dtype=bool),
        state_keys=keys,
        start_state=int(start_state),
        hits_wall=hits,
        p_slip=float(p_slip),
        actions=ORIENTED_ACTIONS,
        letters=ORIENTED_LETTERS,
        state_heading=head,
    )


def _cell_index(grid: Grid, cell_of: np.ndarray, name: str) -> int:
    x, y = grid.coords(name)
    return int(cell_of[y, x])

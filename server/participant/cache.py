"""HotPathCache: where each session's predictions go, kept in memory for POST /api/predictions.

Filled by the writer thread (server/participant/predictions.py) and by GET /api/session
(server/participant/state.py, which reads the trials anyway); read by the writer thread.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple


class CachedTrajectory(NamedTuple):
    id: int
    cells: tuple[str, ...]
    actions: tuple[str, ...]
    states: tuple[str, ...] | None = None  # state keys where the task has them (tank, heading)


class HotTarget(NamedTuple):
    """Where one prediction goes: built from the cache at each lookup (HotPathCache.target)."""

    session_id: int
    session_public_id: str
    trajectory: CachedTrajectory


@dataclass(frozen=True)
class CachedTargets:
    """Where one session's predictions go, as the cache keeps them: (block, maze_position) ->
    (trial id, cells, actions), plain tuples of ints and interned strings. The garbage collector
    stops tracking such tuples, so a study's thousands of sessions add two tracked objects each,
    not two per maze, to what every full collection scans (docs/benchmarks.md, Load)."""

    session_id: int
    session_public_id: str
    mazes: dict[
        tuple[int, int], tuple[int, tuple[str, ...], tuple[str, ...], tuple[str, ...] | None]
    ]


class HotPathCache:
    """What the prediction path keeps in memory: filled by the writer thread and by
    GET /api/session (remember), read by the writer thread. No lock: see remember().

    Trajectories never change once created, so where a token's predictions for a maze go is
    cached, under the token's hash. The session's state is not: the insert itself checks, in its
    WHERE, that the session still has this token and is open (a withdrawal or a completion counts
    from the next request), and a refused row takes the full path. The integer ids are only used
    together with the token, so an id SQLite hands out again after a deletion cannot match.
    """

    MAX_SESSIONS = 10_000  # then it starts again empty, refilled by one query per session

    def __init__(self) -> None:
        self.targets: dict[str, CachedTargets] = {}  # token hash -> its session's mazes
        self.touched: dict[str, float] = {}  # session public id -> monotonic time of last touch

    def remember(
        self,
        token_hash: str,
        session_id: int,
        session_public_id: str,
        trajectories: Iterable[Sequence[Any]],
    ) -> None:
        """Where each maze's predictions go, from (id, block, maze_position, cells, actions[,
        states]) rows (states None or left out for mazes).

        Also called by GET /api/session, which reads them anyway, from the request's thread: the
        session's entry is built whole, then stored in one dict assignment (atomic), so the
        writer thread sees all of it or none.
        """
        if token_hash in self.targets:  # a session's trajectories never change
            return
        if len(self.targets) >= self.MAX_SESSIONS:
            self.targets.clear()
        mazes = {}
        for traj_id, block, position, cells, actions, *rest in trajectories:
            states = rest[0] if rest else None  # rows without states: a maze (or an older caller)
            mazes[(block, position)] = (
                traj_id,
                tuple(sys.intern(c) for c in cells),
                tuple(sys.intern(a) for a in actions),
                tuple(sys.intern(k) for k in states) if states is not None else None,
            )
        self.targets[token_hash] = CachedTargets(session_id, session_public_id, mazes)

    def target(self, token_hash: str, block: int, maze_position: int) -> HotTarget | None:
        cached = self.targets.get(token_hash)
        if cached is None:
            return None
        maze = cached.mazes.get((block, maze_position))
        if maze is None:
            return None
        return HotTarget(cached.session_id, cached.session_public_id, CachedTrajectory(*maze))

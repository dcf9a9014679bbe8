"""A study's preview: for every maze it shows and every condition of it, what the solver says the
robot will do (the epsilon-optimal arrows, err_p, counted steps, visit probabilities)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from server.study.config import LoadedConfig
from server.study.runtime import planned_pairs, solve_all

# A progress report: (fraction done in [0, 1], what is being done, e.g. "solving M2 under
# mdp_b:urdl (5 of 43)"). An exception it raises stops the preview (a job's cancellation).
Progress = Callable[[float, str], None]
# The share of the work that solving takes; describing (the cells' sets and the visit sums) takes
# the rest: about 0.6 on a 200 x 200 maze (docs/studies.md, "Solve jobs").
SOLVE_SHARE = 0.6


def _finite(x: float) -> float | None:
    """JSON has no infinity (a firefighter grid's expected moves): null instead."""
    return x if math.isfinite(x) else None


class _SolveStages:
    """solve_all's stages -> progress: a pair's share counts as done once the next one starts."""

    def __init__(self, total: int, progress: Progress) -> None:
        self.total = max(total, 1)
        self.started = 0
        self.progress = progress

    def __call__(self, maze: str, keys: tuple[str, ...]) -> None:
        done = SOLVE_SHARE * min(self.started, self.total) / self.total
        if not keys:
            self.progress(done, f"building the model of {maze} and solving its task")
            return
        first = min(self.started + 1, self.total)
        self.started += len(keys)
        count = f"{first} of {self.total}"
        if len(keys) > 1:
            count = f"{first}-{min(self.started, self.total)} of {self.total}"
        self.progress(done, f"solving {maze} under {', '.join(keys)} ({count})")


def preview(loaded: LoadedConfig, progress: Progress | None = None) -> dict[str, Any]:
    """{"mazes": {maze: {"layout": rows, "conditions": {key: {"cells", "err_p", "steps",
    "visits"}}}}}: the test mazes and then the practice maze, each with the conditions a session
    can draw on it (mdp_b once per ordering, as "mdp_b:urdl"). `cells` is exactly what
    `python -m solver policy --json` prints: the policy's epsilon-optimal actions per non-wall
    cell, every action on a terminal cell. Solves as startup does (solve_all): slow for large
    grids, so callers run it off the event loop (a solve job reports progress)."""
    stages = None if progress is None else _SolveStages(len(planned_pairs(loaded)), progress)
    solutions = solve_all(loaded, stages)
    mazes: dict[str, Any] = {}
    n = len(solutions)
    for i, ((maze, key), sol) in enumerate(solutions.items()):
        if progress is not None:
            done = SOLVE_SHARE + (1.0 - SOLVE_SHARE) * i / n
            progress(done, f"describing {maze} under {key} ({i + 1} of {n})")
        entry = mazes.setdefault(maze, {"layout": list(loaded.grids[maze].rows), "conditions": {}})
        entry["conditions"][key] = {
            "cells": sol.psi,
            "err_p": _finite(sol.err_p),
            "steps": _finite(sol.steps),
            "visits": sol.visits,
        }
    return {"mazes": mazes}

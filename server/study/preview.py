"""A study's preview: for every maze it shows and every condition of it, what the solver says the
robot will do (the epsilon-optimal arrows, err_p, counted steps, visit probabilities)."""

from __future__ import annotations

import math
from typing import Any

from server.study.config import LoadedConfig
from server.study.runtime import solve_all


def _finite(x: float) -> float | None:
    """JSON has no infinity (a firefighter grid's expected moves): null instead."""
    return x if math.isfinite(x) else None


def preview(loaded: LoadedConfig) -> dict[str, Any]:
    """{"mazes": {maze: {"layout": rows, "conditions": {key: {"cells", "err_p", "steps",
    "visits"}}}}}: the test mazes and then the practice maze, each with the conditions a session
    can draw on it (mdp_b once per ordering, as "mdp_b:urdl"). `cells` is exactly what
    `python -m solver policy --json` prints: the policy's epsilon-optimal actions per non-wall
    cell, every action on a terminal cell. Solves as startup does (solve_all): slow for large
    grids, so callers run it off the event loop."""
    solutions = solve_all(loaded)
    mazes: dict[str, Any] = {}
    for (maze, key), sol in solutions.items():
        entry = mazes.setdefault(maze, {"layout": list(loaded.grids[maze].rows), "conditions": {}})
        entry["conditions"][key] = {
            "cells": sol.psi,
            "err_p": _finite(sol.err_p),
            "steps": _finite(sol.steps),
            "visits": sol.visits,
        }
    return {"mazes": mazes}

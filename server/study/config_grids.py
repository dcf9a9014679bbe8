"""The study config's grids and conditions, read by the solver's own readers (solver/config.py),
every solver error turned into this file's `file: [table] key: message` (ConfigError)."""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from server.study.config_error import ConfigError
from server.study.protocol import Practice
from solver import (
    GRID_TABLES,
    Condition,
    Grid,
    LayoutError,
    SolverConfigError,
    config_conditions,
    config_grid,
    config_orders,
    parse_grid,
)

T = TypeVar("T")


def read_grids(
    path: Path, data: dict[str, Any], test_mazes: Sequence[str], practice: Practice
) -> tuple[dict[str, Grid], str]:
    """The study's grids (test mazes + the practice) and their one kind; every grid table of the
    file is parsed, used or not."""
    # Every grid of the file is parsed, used by a phase or not: a typo in a maze kept for a
    # later version is found now, not when that version starts.
    for table in GRID_TABLES:
        section = data.get(table, {})
        for name in list(section) if isinstance(section, dict) else []:
            solver_call(path, config_grid, data, name)

    grids: dict[str, Grid] = {}
    for name in test_mazes:
        if not any(isinstance(data.get(t), dict) and name in data[t] for t in GRID_TABLES):
            known = [n for t in GRID_TABLES for n in (data.get(t) or {})]
            raise ConfigError(
                path,
                "study.test_mazes",
                f"no [mazes.{name}], [firefighter.{name}] or [oriented.{name}] table (the file"
                f" has {', '.join(known) or 'none'})",
            )
        grids[name] = solver_call(path, config_grid, data, name)
    kinds = sorted({g.kind for g in grids.values()})
    if len(kinds) > 1:
        raise ConfigError(
            path,
            "study.test_mazes",
            f"every test maze is of one kind (one task per study), got {' and '.join(kinds)}"
            f" grids: {', '.join(f'{n} ({g.kind})' for n, g in grids.items())}",
        )
    kind = kinds[0]
    if practice.enabled:
        grids[practice.maze] = practice_grid(path, data, test_mazes, practice, kind)

    return grids, kind


def read_conditions(
    path: Path, data: dict[str, Any], mdp_b: dict[str, Any], kind: str
) -> tuple[tuple[Condition, ...], dict[str, tuple[str, ...]]]:
    """The study's conditions and each mdp_b condition's orderings."""
    conditions = solver_call(path, config_conditions, data)
    condition_orders: dict[str, tuple[str, ...]] = {}
    for c in conditions:
        if c.policy != "mdp_b":
            continue
        if c.name == "mdp_b" and kind != "oriented" and not mdp_b.get("orders"):
            # The paper's orderings are not published: a study names its own (docs/solver.md).
            raise ConfigError(
                path, "mdp_b.orders", "mdp_b is a block policy but no orderings are given"
            )
        keys = solver_call(path, c.solver_keys, kind)
        condition_orders[c.name] = tuple(k.split(":", 1)[1] for k in keys)
    if mdp_b:
        solver_call(path, config_orders, data, kind)  # validated even when no condition uses it

    return conditions, condition_orders


def practice_grid(
    path: Path, data: dict[str, Any], test_mazes: Sequence[str], p: Practice, kind: str
) -> Grid:
    """The practice maze: its own layout ([study.practice] layout/start, parsed as the study's
    kind) or a grid table of that name; of the same kind as the test mazes (the same task)."""
    if p.maze in test_mazes:
        raise ConfigError(path, "study.practice.maze", f"{p.maze} is also a test maze")
    if p.layout is not None:
        grid = _practice_grid(path, p.layout, p.start, p.maze, kind)
    elif any(isinstance(data.get(t), dict) and p.maze in data[t] for t in GRID_TABLES):
        grid = solver_call(path, config_grid, data, p.maze)
        if p.start is not None:  # the practice's own start overrides the table's
            grid = _practice_grid(path, "\n".join(grid.rows), p.start, p.maze, grid.kind)
    else:
        raise ConfigError(
            path, "study.practice", f"maze {p.maze} has no layout and no [mazes.{p.maze}]"
        )
    if grid.kind != kind:
        raise ConfigError(
            path,
            "study.practice.maze",
            f"{p.maze} is a {grid.kind} grid but the test mazes are {kind} grids (the practice"
            " teaches the same task)",
        )
    return grid


def solver_call(path: Path, reader: Callable[..., T], *args: Any) -> T:
    """A solver config reader, its SolverConfigError as this file's ConfigError: a flat table's
    option joins the key ([solver.turbo]); a grid's error keeps its table ([mazes.M1]) and says
    the line and cell as the layout parser does ("M1: line 2, cell F10: ...")."""
    try:
        return reader(*args)
    except SolverConfigError as e:
        if isinstance(e.__cause__, LayoutError):
            raise ConfigError(path, e.key, str(e.__cause__)) from e
        key, message = e.key, e.message
        option, sep, rest = message.partition(": ")
        if "." not in key and sep and re.fullmatch(r"[a-z_]+", option):
            key, message = f"{key}.{option}", rest
        raise ConfigError(path, key, message) from e


def _practice_grid(path: Path, layout: str, start: str | None, name: str, kind: str) -> Grid:
    """The practice maze's own layout ([study.practice] layout/start: not a solver table)."""
    try:
        return parse_grid(layout, kind=kind, start=start, name=name)
    except (LayoutError, ValueError) as e:
        raise ConfigError(path, "study.practice.layout", str(e)) from e

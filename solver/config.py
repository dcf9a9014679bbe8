"""The solver's tables of a study config (a dict, the TOML parsed by the caller): options, grids.

[solver] (SOLVER_OPTIONS), [mdp_b] orders / oriented_orders, and the grids [mazes.NAME],
[firefighter.NAME], [oriented.NAME]. Errors are SolverConfigError: `key` is the table
("mazes.M1"), `message` starts with the key inside it ("layout: ..."); their str() is the one-line
text these readers have always printed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from solver.errors import LayoutError, SolverConfigError
from solver.grid import KINDS, Grid, parse_grid
from solver.models import KIND_LETTERS
from solver.policies import parse_order

SOLVER_OPTIONS: tuple[str, ...] = (
    "epsilon",
    "p_slip",
    "gamma_maze",
    "gamma_firefighter",
    "softmax_tau",
    "mix_lambda",
)
"""Keys of the [solver] table; gamma_maze applies to mazes and oriented grids (both SSPs)."""

GRID_TABLES: dict[str, str] = {
    "mazes": "maze",
    "firefighter": "firefighter",
    "oriented": "oriented",
}
"""Config table of each grid kind -> the kind, in the order tables are searched and listed."""

DEFAULT_ORDERS: tuple[str, ...] = ("urdl", "rudl", "drul", "lurd")  # as study_configs/paper.toml
# Each letter once first, once second, once last (a Latin square, like the paper's four orderings
# that start with four different actions): forward-first, forward-last and forward-in-between.
DEFAULT_ORIENTED_ORDERS: tuple[str, ...] = ("flr", "lrf", "rfl")
_ORDERS_KEY = {"maze": "orders", "firefighter": "orders", "oriented": "oriented_orders"}
_DEFAULT_ORDERS = {
    "maze": DEFAULT_ORDERS,
    "firefighter": DEFAULT_ORDERS,
    "oriented": DEFAULT_ORIENTED_ORDERS,
}
# (low, high, low included, high included) of each numeric [solver] option
_RANGES: dict[str, tuple[float, float, bool, bool]] = {
    "epsilon": (0.0, math.inf, False, False),
    "p_slip": (0.0, 1.0, True, True),
    "gamma_maze": (0.0, 1.0, False, True),
    "gamma_firefighter": (0.0, 1.0, False, False),  # no terminal state: gamma < 1
    "softmax_tau": (0.0, math.inf, False, False),
    "mix_lambda": (0.0, 1.0, True, True),
}


def _table(config: Mapping[str, Any], name: str) -> Mapping[str, Any]:
    section = config.get(name, {})
    if not isinstance(section, Mapping):
        raise SolverConfigError(
            name, f"must be a table ([{name}])", text=f"[{name}] must be a table"
        )
    return section


def check_number(
    key: str, option: str, value: Any, low: float, high: float, low_in: bool, high_in: bool
) -> float:
    """value as a float inside the interval, else SolverConfigError(key, "option: must be ...")."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        ok = (value >= low if low_in else value > low) and (
            value <= high if high_in else value < high
        )
    if not ok:
        if high == math.inf:
            what = f"a number {'>=' if low_in else '>'} {low:g}"
        else:
            what = f"a number in {'[' if low_in else '('}{low:g}, {high:g}{']' if high_in else ')'}"
        raise SolverConfigError(key, f"{option}: must be {what}, got {value!r}")
    return float(value)


def solver_table(config: Mapping[str, Any]) -> dict[str, float]:
    """The [solver] table, validated: known options only, each a number in its range."""
    opts = dict(_table(config, "solver"))
    unknown = sorted(set(opts) - set(SOLVER_OPTIONS))
    if unknown:
        raise SolverConfigError(
            "solver",
            f"{unknown[0]}: unknown option; known: {', '.join(SOLVER_OPTIONS)}",
            text=f"[solver]: unknown option(s) {', '.join(unknown)}",
        )
    return {k: check_number("solver", k, v, *_RANGES[k]) for k, v in opts.items()}


def solve_options(config: Mapping[str, Any], kind: str) -> dict[str, Any]:
    """Keyword arguments of solve_policy from the [solver] table for a grid kind (gamma_maze for
    mazes and oriented grids, gamma_firefighter for firefighter grids)."""
    if kind not in KINDS:
        raise ValueError(f"unknown grid kind {kind!r}; expected one of {', '.join(KINDS)}")
    opts = solver_table(config)
    out: dict[str, Any] = {}
    for key in ("epsilon", "p_slip", "softmax_tau", "mix_lambda"):
        if key in opts:
            out[key] = opts[key]
    g = opts.get("gamma_firefighter" if kind == "firefighter" else "gamma_maze")
    if g is not None:
        out["gamma"] = g
    return out


def config_orders(config: Mapping[str, Any], kind: str = "maze") -> tuple[str, ...]:
    """The mdp_b orderings of a grid kind, validated: [mdp_b] orders (mazes and firefighter grids,
    permutations of u r d l; default DEFAULT_ORDERS) or [mdp_b] oriented_orders (oriented grids,
    permutations of f l r; default DEFAULT_ORIENTED_ORDERS)."""
    if kind not in KINDS:
        raise ValueError(f"unknown grid kind {kind!r}; expected one of {', '.join(KINDS)}")
    key, letters = _ORDERS_KEY[kind], KIND_LETTERS[kind]
    raw = _table(config, "mdp_b").get(key, _DEFAULT_ORDERS[kind])
    if not isinstance(raw, (list, tuple)) or not all(isinstance(o, str) for o in raw):
        example = f'"{letters}"'
        raise SolverConfigError(
            "mdp_b",
            f"{key}: must be a list of strings such as {example}",
            text=f"[mdp_b] {key} must be a list of strings such as {example}",
        )
    if not raw:
        raise SolverConfigError(
            "mdp_b", f"{key}: is empty (give at least one ordering)", text=f"[mdp_b] {key} is empty"
        )
    for o in raw:
        try:
            parse_order(o, letters)
        except ValueError as exc:
            raise SolverConfigError("mdp_b", f"{key}: {exc}") from None
    return tuple(raw)


def _layout_message(text: str, name: str) -> str:
    """A LayoutError's text as a message inside the grid's table: 'layout: ...' or 'start: ...'."""
    if text.startswith(f"{name}: "):
        text = text[len(name) + 2 :]
    if text.startswith("start heading"):
        return f"start_heading: {text}"
    if text.startswith("start"):
        return f"start: {text}"
    return f"layout: {text}"


def config_grid(config: Mapping[str, Any], name: str) -> Grid:
    """Parse grid `name` of a config dict ([mazes.NAME], [firefighter.NAME] or [oriented.NAME]).

    [oriented.NAME] takes start_heading (N, E, S or W; default N) beside layout, start and
    test_phase. A name defined in two of these tables is refused (solutions are keyed by name).
    """
    found: list[tuple[str, str, Any]] = []
    for table, kind in GRID_TABLES.items():
        section = config.get(table, {})
        if not isinstance(section, Mapping):
            raise SolverConfigError(
                table,
                f"must be a table of grids ([{table}.NAME])",
                text=f"[{table}] must be a table of grids",
            )
        if name in section:
            found.append((table, kind, section[name]))
    if not found:
        known = [n for t in GRID_TABLES for n in _grid_names(config, t)]
        text = f"unknown maze {name!r}; the config has {', '.join(known) or 'none'}"
        raise SolverConfigError("mazes", f"{name}: {text}", text=text)
    if len(found) > 1:
        where = " and ".join(f"[{t}.{name}]" for t, _, _ in found)
        raise SolverConfigError(
            f"{found[1][0]}.{name}", f"layout: the grid name {name} is used twice ({where})"
        )
    table, kind, entry = found[0]
    key = f"{table}.{name}"
    where = f"[{key}]"
    if not isinstance(entry, Mapping):
        raise SolverConfigError(
            key,
            "layout: missing (the grid must be a table with a 'layout')",
            text=f"{where} must be a table with a 'layout'",
        )
    layout, start = entry.get("layout"), entry.get("start")
    if not isinstance(layout, str):
        raise SolverConfigError(
            key,
            "layout: must be a string (a ''' block of rows)",
            text=f"{where}: 'layout' must be a string (a ''' block of rows)",
        )
    if start is not None and not isinstance(start, str):
        raise SolverConfigError(
            key,
            'start: must be a cell name such as "B2"',
            text=f"{where}: 'start' must be a cell name such as \"B2\"",
        )
    for flag in ("test_phase", "reconstruction"):
        if flag in entry and not isinstance(entry[flag], bool):
            raise SolverConfigError(
                key,
                f"{flag}: must be true or false",
                text=f"{where}: '{flag}' must be true or false",
            )
    heading = entry.get("start_heading")
    if heading is not None and kind != "oriented":
        raise SolverConfigError(
            key, f"start_heading: only [oriented.NAME] grids have a heading (this is a {kind})"
        )
    if heading is not None and not isinstance(heading, str):
        raise SolverConfigError(key, 'start_heading: must be one of "N", "E", "S", "W"')
    try:
        return parse_grid(layout, kind=kind, start=start, name=name, start_heading=heading)
    except LayoutError as exc:
        raise SolverConfigError(key, _layout_message(str(exc), name), text=str(exc)) from exc


def _grid_names(config: Mapping[str, Any], table: str) -> list[str]:
    section = config.get(table, {})
    return list(section) if isinstance(section, Mapping) else []


def config_test_grids(config: Mapping[str, Any]) -> list[Grid]:
    """Every grid with test_phase = true: [mazes.*], then [firefighter.*], then [oriented.*], each
    table in file order."""
    names = []
    for table in GRID_TABLES:
        for name in _grid_names(config, table):
            entry = config[table][name]
            if isinstance(entry, Mapping) and entry.get("test_phase", False):
                names.append(name)
    return [config_grid(config, n) for n in names]

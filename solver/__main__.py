"""Command line: `python -m solver table ...` (Table 1 model columns per test grid x condition),
`... policy ...` (psi maps of one policy on one grid).

Bad input (missing file, bad layout or config, unknown maze or policy) exits with code 2 and one
line on stderr naming the file (and line and cell where it applies).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tomllib
from pathlib import Path
from typing import Any, NoReturn

from solver.conditions import policy_table, table_rows
from solver.config import (
    DEFAULT_ORDERS,
    DEFAULT_ORIENTED_ORDERS,
    config_grid,
    solve_options,
)
from solver.errors import SolverError
from solver.evaluation import PolicySolution, solve_policy
from solver.grid import HEADINGS, KINDS, Grid, column_letters, parse_grid

EXIT_BAD_INPUT = 2

_GLYPHS = {
    frozenset({"up"}): "↑",
    frozenset({"right"}): "→",
    frozenset({"down"}): "↓",
    frozenset({"left"}): "←",
    frozenset({"up", "down"}): "↕",
    frozenset({"left", "right"}): "↔",
    frozenset({"up", "right"}): "↗",
    frozenset({"down", "right"}): "↘",
    frozenset({"down", "left"}): "↙",
    frozenset({"up", "left"}): "↖",
}
# oriented robot: forward is drawn as the heading's arrow, turns as rotations
_HEADING_ARROWS = dict(zip(HEADINGS, "↑→↓←", strict=True))
_TURN_GLYPHS = {frozenset({"turn_left"}): "↺", frozenset({"turn_right"}): "↻"}
_ORIENTED_LEGEND = "forward ↑ → ↓ ← (the heading), ↺ turn left, ↻ turn right, + several actions"


class BadInput(Exception):
    """Anything the user got wrong; printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, not usage + message
        raise BadInput(f"{self.prog}: {message}")


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _read_config(path: str) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise BadInput(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise BadInput(f"{path}: bad TOML: {exc}") from None
    except OSError as exc:
        raise BadInput(f"{path}: {exc.strerror or exc}") from None


def _read_layout(path: str, kind: str, start: str | None, start_heading: str | None) -> Grid:
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise BadInput(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise BadInput(f"{path}: cannot read: {exc}") from None
    try:
        heading = start_heading if kind == "oriented" else None
        if start_heading is not None and kind != "oriented":
            raise BadInput(f"{path}: --start-heading applies to --kind oriented only")
        return parse_grid(text, kind=kind, start=start, name=Path(path).stem, start_heading=heading)
    except SolverError as exc:
        # parse_grid prefixes the grid name; the file path says more
        msg = str(exc)
        stem = Path(path).stem + ": "
        raise BadInput(f"{path}: {msg[len(stem) :] if msg.startswith(stem) else msg}") from None


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if args.epsilon is not None:
        out["epsilon"] = args.epsilon
    if args.p_slip is not None:
        out["p_slip"] = args.p_slip
    if args.gamma is not None:
        out["gamma"] = args.gamma
    for key in ("softmax_tau", "mix_lambda"):
        if getattr(args, key, None) is not None:
            out[key] = getattr(args, key)
    return out


def _fmt(x: float | int) -> str:
    if isinstance(x, float) and not math.isfinite(x):
        return str(x)
    return f"{x:g}" if isinstance(x, int) else f"{x:.6g}"


def cmd_table(args: argparse.Namespace) -> int:
    if args.layout:
        if args.config:
            raise BadInput("table: give either CONFIG or --layout FILE, not both")
        grid = _read_layout(args.layout, args.kind, args.start, args.start_heading)
        try:
            rows = table_rows([grid], DEFAULT_ORDERS + DEFAULT_ORIENTED_ORDERS, _overrides(args))
        except ValueError as exc:  # a bad option value
            raise BadInput(f"{args.layout}: {exc}") from None
    else:
        if not args.config:
            raise BadInput("table: give CONFIG or --layout FILE")
        if args.start_heading is not None:
            raise BadInput(
                "table: --start-heading goes with --layout (a config sets start_heading in"
                " [oriented.NAME])"
            )
        config = _read_config(args.config)
        try:
            rows = policy_table(config, _overrides(args))
        except (SolverError, ValueError, TypeError, KeyError, AttributeError) as exc:
            raise BadInput(f"{args.config}: {exc}") from None
    if args.json:
        print(json.dumps(rows))
    else:
        print(f"{'maze':<8} {'policy':<12} {'steps':>8} {'err_p':>10}")
        for r in rows:
            print(f"{r['maze']:<8} {r['policy']:<12} {_fmt(r['steps']):>8} {_fmt(r['err_p']):>10}")
    return 0


def _arrow_map(sol: PolicySolution, suffix: str = "", heading: str | None = None) -> list[str]:
    grid = sol.grid
    goals = set(grid.goals)
    waters = set(grid.waters)
    lines = []
    for y in range(grid.height - 1, -1, -1):
        out = []
        for x in range(grid.width):
            name = grid.cell_name(x, y)
            ch = grid.char_at(x, y)
            if ch == "#":
                out.append("#")
            elif grid.kind in ("maze", "oriented") and name in goals:
                out.append("G")
            elif grid.kind == "firefighter" and (name in goals or name in waters):
                out.append("F" if name in goals else "W")
            else:
                acts = frozenset(sol.psi[name + suffix])
                if heading is None:
                    out.append(_GLYPHS.get(acts, "+"))
                elif acts == {"forward"}:
                    out.append(_HEADING_ARROWS[heading])
                else:
                    out.append(_TURN_GLYPHS.get(acts, "+"))
        lines.append(f"{y:>3} " + "".join(out))
    lines.append("    " + "".join(column_letters(x)[-1] for x in range(grid.width)))
    return lines


def cmd_policy(args: argparse.Namespace) -> int:
    if args.layout:
        if args.config:
            raise BadInput("policy: give either CONFIG --maze NAME or --layout FILE, not both")
        grid = _read_layout(args.layout, args.kind, args.start, args.start_heading)
        opts = _overrides(args)
        source = args.layout
    else:
        if not args.config or not args.maze:
            raise BadInput("policy: give CONFIG --maze NAME or --layout FILE")
        config = _read_config(args.config)
        try:
            grid = config_grid(config, args.maze)
            opts = {**solve_options(config, grid.kind), **_overrides(args)}
            if args.start_heading is not None:
                if grid.kind != "oriented":
                    raise BadInput(
                        f"{args.config}: --start-heading: {grid.name} is a {grid.kind}, not an"
                        " oriented grid"
                    )
                grid = parse_grid(
                    "\n".join(grid.rows),
                    kind=grid.kind,
                    start=grid.start,
                    name=grid.name,
                    start_heading=args.start_heading,
                )
        except (SolverError, ValueError, TypeError, KeyError, AttributeError) as exc:
            raise BadInput(f"{args.config}: {exc}") from None
        source = args.config
    try:
        sol = solve_policy(grid, args.policy, **opts)
    except ValueError as exc:  # unknown policy or option; solver errors propagate to main
        raise BadInput(f"{source}: {exc}") from None
    if args.json:
        print(json.dumps({"cells": sol.psi}))
        return 0
    print(f"{grid.name} {args.policy}: err_p {_fmt(sol.err_p)}, steps {_fmt(sol.steps)}")
    if grid.kind == "firefighter":
        for suffix in (":empty", ":full"):
            print(f"tank {suffix[1:]}:")
            print("\n".join(_arrow_map(sol, suffix)))
    elif grid.kind == "oriented":
        print(f"start {grid.start} facing {grid.start_heading}; {_ORIENTED_LEGEND}")
        for h in HEADINGS:
            print(f"heading {h}:")
            print("\n".join(_arrow_map(sol, f":{h}", h)))
    else:
        print("\n".join(_arrow_map(sol)))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="python -m solver", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("config", nargs="?", help="study config TOML (study_configs/paper.toml)")
        p.add_argument(
            "--layout", help="an ASCII layout file instead of a config (name = file stem)"
        )
        p.add_argument("--start", help="start cell (paper name, e.g. B2) for a layout without S")
        p.add_argument("--json", action="store_true", help="machine-readable output")
        p.add_argument("--epsilon", type=float, help="epsilon of the epsilon-optimal sets (1e-3)")
        p.add_argument("--gamma", type=float, help="discount (1 for mazes, 0.99 for firefighter)")
        p.add_argument("--p-slip", dest="p_slip", type=float, help="2-cell move probability (0.5)")
        p.add_argument("--kind", choices=KINDS, default="maze", help="kind of --layout (maze)")
        p.add_argument(
            "--start-heading",
            dest="start_heading",
            choices=tuple(HEADINGS),
            help="oriented grids: the robot's heading at the start (N)",
        )

    t = sub.add_parser(
        "table",
        help="steps and err_p per test grid x condition (default mdp_s, mdp_b, pred_action)",
    )
    common(t)
    t.set_defaults(func=cmd_table)
    p = sub.add_parser("policy", help="epsilon-optimal action sets of one policy on one grid")
    common(p)
    p.add_argument("--maze", help="maze, firefighter or oriented grid name in CONFIG (M1, F1...)")
    p.add_argument(
        "--policy",
        required=True,
        help="mdp_s, mdp_b:ORDER (mdp_b:urdl; oriented grids: mdp_b:flr), pred_action, pred_state,"
        " random",
    )
    p.add_argument(
        "--softmax-tau",
        dest="softmax_tau",
        type=float,
        help="the observer as a softmax over the task's Q with this temperature (default mdp_s)",
    )
    p.add_argument(
        "--mix-lambda",
        dest="mix_lambda",
        type=float,
        help="pred_*: reward lambda R_pred + (1 - lambda) R_task (default 1)",
    )
    p.set_defaults(func=cmd_policy)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        return int(args.func(args))
    except BadInput as exc:
        print(f"error: {_one_line(str(exc))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except SolverError as exc:
        print(f"error: {_one_line(str(exc))}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())

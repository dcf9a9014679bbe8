"""Shared test data: the paper's config, Table 1, and parsed grids."""

from __future__ import annotations

import json
import tomllib
from functools import cache
from pathlib import Path

from solver import Grid
from solver.evaluation import config_grid

REPO = Path(__file__).resolve().parents[2]
CONFIG_PATH = REPO / "study_configs" / "paper.toml"


def _table1_path() -> Path:
    """shared/paper/table1.json beside the checkout (CI), or beside an ancestor of it (a git
    worktree such as /work/wt/NAME, whose shared/ is two levels up)."""
    for parent in REPO.parents:
        path = parent / "shared/paper/table1.json"
        if path.exists():
            return path
    return REPO.parent / "shared/paper/table1.json"


TABLE1_PATH = _table1_path()
POLICY_OF = {"pi_1": "mdp_s", "pi_2": "mdp_b", "pi_3": "pred_action"}


@cache
def config() -> dict:
    with open(CONFIG_PATH, "rb") as fh:
        return tomllib.load(fh)


@cache
def table1() -> dict[tuple[str, str], tuple[float, float]]:
    """(maze, policy) -> (steps, err_p) of the paper's Table 1."""
    data = json.loads(TABLE1_PATH.read_text())
    return {
        (maze, POLICY_OF[pi]): (float(steps), float(err_p))
        for pi, maze, steps, err_p, *_ in data["rows"]
        if maze != "sum"
    }


@cache
def grid(name: str) -> Grid:
    return config_grid(config(), name)


def all_grid_names() -> list[str]:
    return list(config()["mazes"]) + list(config()["firefighter"])

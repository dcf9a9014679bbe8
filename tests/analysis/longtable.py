"""A seeded, hand-shaped prediction study written as the export's predictions CSV: participants
who differ in skill, conditions that differ in difficulty, mazes of different lengths, cells of
different difficulty, a practice block (to be left out), booleans as true/false."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

from server.admin.export import CODEBOOK, csv_cell

CONDITIONS = ("mdp_s", "mdp_b", "pred_action")
MAZES = ("A1", "A2", "A3", "A4")
ACTIONS = ("up", "right", "down", "left")
EFFECT = {"mdp_s": 0.0, "mdp_b": 0.5, "pred_action": 1.0}  # on the logit of a correct guess
RT_EFFECT = {"mdp_s": 0.0, "mdp_b": 0.06, "pred_action": -0.04}  # on log RT


def cell_name(step: int) -> str:
    return f"{'BCDEFGHI'[step % 8]}{step // 8 + 1}"


def cell_difficulty(maze: str, step: int) -> float:
    """A fixed per-cell offset on the logit (the model's expectation below follows it)."""
    return 0.8 * np.sin(3.0 * step + MAZES.index(maze))


def model_cell_error(condition: str, maze: str, step: int) -> float:
    """The 'model' of these data: the error probability of an average participant."""
    return float(1.0 / (1.0 + np.exp(0.3 + EFFECT[condition] + cell_difficulty(maze, step))))


def trajectory_length(maze: str) -> int:
    return 7 + 2 * MAZES.index(maze)


def expectations() -> dict[str, dict[str, dict[str, Any]]]:
    """model_expectations' shape: per condition and maze, err_p and the per-cell error."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for c in CONDITIONS:
        for m in MAZES:
            cells = {cell_name(s): model_cell_error(c, m, s) for s in range(trajectory_length(m))}
            err_p = sum(cells.values())
            out.setdefault(c, {})[m] = {
                "err_p": err_p,
                "err_p_counted": err_p - cells[cell_name(0)],
                "cell_error": cells,
            }
    return out


def make_rows(
    design: str = "within", n: int = 14, seed: int = 3, skill_sd: float = 0.7
) -> list[dict[str, Any]]:
    rng = np.random.default_rng(seed)
    rows: list[dict[str, Any]] = []
    for i in range(n):
        sid = f"5e55{i:04d}-0000-4000-8000-{i:012d}"
        skill = rng.normal(0.0, skill_sd)
        speed = rng.normal(0.0, 0.15)
        conds = list(CONDITIONS) if design == "within" else [CONDITIONS[i % len(CONDITIONS)]]
        order = [conds[j] for j in rng.permutation(len(conds))]
        for step in range(3):  # practice: left out by the analysis
            rows.append(_row(sid, i, "practice", 0, "random", "P1", 0, step, "up", "up", 500.0))
        for block, condition in enumerate(order, start=1):
            for position, k in enumerate(rng.permutation(len(MAZES))):
                maze = MAZES[k]
                for step in range(trajectory_length(maze)):
                    robot = ACTIONS[int(rng.integers(4))]
                    logit = 0.3 + EFFECT[condition] + cell_difficulty(maze, step) + skill
                    if rng.random() < 1.0 / (1.0 + np.exp(-logit)):
                        key = robot
                    else:
                        key = ACTIONS[(ACTIONS.index(robot) + int(rng.integers(1, 4))) % 4]
                    log_rt = np.log(450.0) + RT_EFFECT[condition] + speed + 0.02 * k
                    rt = float(np.exp(log_rt + rng.normal(0.0, 0.3)))
                    rows.append(
                        _row(sid, i, "test", block, condition, maze, position, step, robot, key, rt)
                    )
    return rows


def _row(
    sid: str,
    i: int,
    phase: str,
    block: int,
    policy: str,
    maze: str,
    position: int,
    step: int,
    robot: str,
    key: str,
    rt: float,
) -> dict[str, Any]:
    return {
        "study": "test-v1",
        "participant_id": f"P{i:03d}",
        "session_id": sid,
        "phase": phase,
        "block": block,
        "policy": policy,
        "bias_order": "urdl" if policy == "mdp_b" else None,
        "robot_color": "blue",
        "maze": maze,
        "maze_position": position,
        "step": step,
        "cell": cell_name(step),
        "robot_action": robot,
        "predicted_action": key,
        "correct": key == robot,
        "rt_ms": round(rt, 3),
        "onset_ts": 1000.0,
        "key_ts": 1000.0 + rt,
        "time_origin": 1.7e12,
        "early_presses": 0,
        "received_at": None,
        "first_step": step == 0,
        "client_id": f"c-{sid}-{block}-{position}-{step}",
    }


def write_csv(rows: list[dict[str, Any]], path: Path) -> Path:
    """The rows as the export writes predictions.csv (its columns, its cell formatting)."""
    columns = list(CODEBOOK["predictions"])
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        for row in rows:
            writer.writerow([csv_cell(row.get(c)) for c in columns])
    return path

"""The long table of a prediction study: one row per included test-phase prediction, checked
and typed, and the per-participant summaries every statistic starts from (Table 1's counting:
errors over counted steps, the first response of each maze excluded by default). The design
(within or between subjects, conditions and labels, mazes) travels with it."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

__all__ = [
    "CONCAT",
    "DESIGNS",
    "PREDICTION_COLUMNS",
    "TRAJECTORY",
    "Design",
    "concat_units",
    "counted_predictions",
    "maze_list",
    "prediction_frame",
    "unit_summaries",
]

PREDICTION_COLUMNS: tuple[str, ...] = (
    "session_id",
    "participant_id",
    "condition",
    "maze",
    "block",
    "maze_position",
    "step",
    "cell",
    "robot_action",
    "predicted_action",
    "correct",
    "rt_ms",
)
DESIGNS = ("within", "between")
CONCAT = "⊕"  # Table 1's "as if the mazes were concatenated" row
TRAJECTORY = ["session_id", "block", "maze_position"]
_TRUE = {"true", "1", "t", "yes"}
_FALSE = {"false", "0", "f", "no"}


@dataclass(frozen=True)
class Design:
    """Who saw which condition: "within" (every participant every condition, the paper's) or
    "between" (one condition each); conditions in the order the tables list them (the first is
    the mixed models' reference), their labels, and the test mazes (empty: those in the data)."""

    kind: str
    conditions: tuple[str, ...]
    labels: Mapping[str, str] = field(default_factory=dict)
    mazes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.kind not in DESIGNS:
            raise ValueError(f"design: kind must be one of {', '.join(DESIGNS)}, got {self.kind!r}")
        if not self.conditions or len(set(self.conditions)) != len(self.conditions):
            raise ValueError(f"design: conditions must be distinct, got {list(self.conditions)}")

    def label(self, condition: str) -> str:
        return self.labels.get(condition, condition)


def _as_bool(values: pd.Series) -> pd.Series:
    if values.dtype == bool:
        return values
    text = values.astype(str).str.strip().str.lower()
    bad = ~text.isin(_TRUE | _FALSE)
    if bad.any():
        raise ValueError(f"correct: not a boolean: {values[bad].iloc[0]!r} (true/false or 1/0)")
    return text.isin(_TRUE)


def prediction_frame(predictions: pd.DataFrame | Iterable[Mapping[str, Any]]) -> pd.DataFrame:
    """The long table checked and typed: PREDICTION_COLUMNS plus `state` (the solver's state key,
    default the cell). Accepts the export's `policy` for `condition` and keeps `phase == "test"`
    rows when a phase column is present. A missing column or a bad value raises ValueError."""
    df = (
        predictions.copy()
        if isinstance(predictions, pd.DataFrame)
        else pd.DataFrame(list(predictions))
    )
    if "condition" not in df.columns and "policy" in df.columns:
        df = df.rename(columns={"policy": "condition"})
    missing = [c for c in PREDICTION_COLUMNS if c not in df.columns]
    if missing and len(df):
        raise ValueError(f"predictions: missing column(s) {', '.join(missing)}")
    if not len(df):
        return pd.DataFrame({c: pd.Series(dtype=object) for c in (*PREDICTION_COLUMNS, "state")})
    if "phase" in df.columns:
        df = df[df["phase"].astype(str) == "test"]
    out = pd.DataFrame(index=df.index)
    for c in ("session_id", "participant_id", "condition", "maze", "cell"):
        out[c] = df[c].astype(str)
    for c in ("robot_action", "predicted_action"):
        out[c] = df[c].fillna("").astype(str)
    for c in ("block", "maze_position", "step"):
        v = pd.to_numeric(df[c], errors="coerce")
        if v.isna().any() or (v != v.round()).any():
            raise ValueError(f"{c}: not an integer: {df[c][v.isna() | (v != v.round())].iloc[0]!r}")
        out[c] = v.astype(int)
    rt = pd.to_numeric(df["rt_ms"], errors="coerce")
    if rt.isna().any() or not np.isfinite(rt).all():
        raise ValueError(f"rt_ms: not a finite number: {df['rt_ms'][~np.isfinite(rt)].iloc[0]!r}")
    out["rt_ms"] = rt.astype(float)
    out["correct"] = _as_bool(df["correct"])
    out["state"] = out["cell"]
    if "state" in df.columns:  # the export's state is empty for mazes: the cell is the state
        given = df["state"].notna() & (df["state"].astype(str) != "")
        out.loc[given, "state"] = df.loc[given, "state"].astype(str)
    return out.reset_index(drop=True)


def counted_predictions(frame: pd.DataFrame, exclude_first_step: bool = True) -> pd.DataFrame:
    """The rows every statistic counts: step 0 (the maze's first response) dropped when the
    paper's rule is on."""
    return frame[frame["step"] != 0] if exclude_first_step else frame


def unit_summaries(frame: pd.DataFrame, exclude_first_step: bool = True) -> pd.DataFrame:
    """One row per (session, condition, maze), as Table 1 counts: errors and counted steps
    summed over its trajectories, rt_mean = the mean of each trajectory's mean RT over counted
    steps (NaN without any), rt_sum for the pooled ⊕ mean. A trajectory whose only step is the
    excluded first one still counts, with 0 errors (as in Table 1)."""
    cols = ["session_id", "participant_id", "condition", "maze"]
    if not len(frame):
        return pd.DataFrame(columns=[*cols, "errors", "steps", "rt_sum", "rt_mean"])
    traj = frame.groupby(TRAJECTORY, sort=False).agg(
        participant_id=("participant_id", "first"),
        condition=("condition", "first"),
        maze=("maze", "first"),
    )
    counted = counted_predictions(frame, exclude_first_step)
    g = counted.assign(wrong=~counted["correct"]).groupby(TRAJECTORY, sort=False)
    traj = traj.join(
        pd.DataFrame(
            {"errors": g["wrong"].sum(), "steps": g["rt_ms"].size(), "rt_sum": g["rt_ms"].sum()}
        )
    ).fillna({"errors": 0, "steps": 0, "rt_sum": 0.0})
    traj = traj.reset_index()
    traj["rt_traj"] = traj["rt_sum"] / traj["steps"].where(traj["steps"] > 0)
    units = traj.groupby(["session_id", "condition", "maze"], sort=False).agg(
        participant_id=("participant_id", "first"),
        errors=("errors", "sum"),
        steps=("steps", "sum"),
        rt_sum=("rt_sum", "sum"),
        rt_mean=("rt_traj", "mean"),
    )
    return units.reset_index()[[*cols, "errors", "steps", "rt_sum", "rt_mean"]]


def maze_list(design: Design, frame: pd.DataFrame) -> list[str]:
    return list(design.mazes) or sorted(frame["maze"].unique().tolist())


def concat_units(units: pd.DataFrame, mazes: Sequence[str]) -> pd.DataFrame:
    """Per (session, condition): totals over the mazes, for the sessions with every maze."""
    sel = units[units["maze"].isin(mazes)]
    g = sel.groupby(["session_id", "condition"], sort=False)
    out = g.agg(
        n_mazes=("maze", "nunique"),
        errors=("errors", "sum"),
        rt_sum=("rt_sum", "sum"),
        steps=("steps", "sum"),
    ).reset_index()
    return out[out["n_mazes"] == len(mazes)]

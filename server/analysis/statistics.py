"""Inferential statistics of a prediction study, for `analysis.json` under `statistics`.

Input: the long table of included test-phase predictions (server/analysis/long_table.py: one row
per prediction, the columns of `PREDICTION_COLUMNS`, `policy` accepted for `condition` as the
export names it), a `Design` (within or between subjects, the ordered conditions and their
labels, the test mazes) and, optionally, the model's expectations (`model_expectations`).
Output: a JSON-ready dict (no NaN, finite floats). Pure: no database, no web. Definitions in
docs/analysis.md, "Statistics".
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from server.analysis.bootstrap import bootstrap_table1
from server.analysis.long_table import (
    CONCAT,
    DESIGNS,
    PREDICTION_COLUMNS,
    TRAJECTORY,
    Design,
    concat_units,
    counted_predictions,
    maze_list,
    prediction_frame,
    unit_summaries,
)
from server.analysis.mixed_models import mixed_log_rt, mixed_logistic
from server.analysis.model_agreement import (
    ExpectationProvider,
    human_vs_model,
    model_expectations,
)
from server.analysis.nonparametric import (
    finite,
    friedman,
    kruskal,
    mann_whitney_pairwise,
    wilcoxon_pairwise,
)

__all__ = [
    "CONCAT",
    "DESIGNS",
    "PREDICTION_COLUMNS",
    "TRAJECTORY",
    "Design",
    "ExpectationProvider",
    "bootstrap_table1",
    "compute_statistics",
    "counted_predictions",
    "human_vs_model",
    "model_expectations",
    "prediction_frame",
    "rank_tests",
    "unit_summaries",
]


def _describe(values: np.ndarray) -> dict[str, Any]:
    return {
        "n": int(values.size),
        "mean": finite(values.mean()) if values.size else None,
        "median": finite(np.median(values)) if values.size else None,
        "sd": finite(values.std(ddof=1)) if values.size > 1 else None,
    }


def _within(
    per_unit: pd.DataFrame, conditions: Sequence[str], where: str, warn: Any
) -> dict[str, Any]:
    """Friedman + pairwise Wilcoxon over the sessions with a value in every condition."""
    wide = per_unit.pivot_table(
        index="session_id", columns="condition", values="errors", aggfunc="sum"
    )
    wide = wide.reindex(columns=list(conditions)).dropna()
    table = wide.to_numpy(dtype=float).reshape(len(wide), len(conditions))
    return {
        "friedman": friedman(table, f"{where} friedman", warn),
        "pairwise": wilcoxon_pairwise(table, conditions, f"{where} wilcoxon", warn),
        "descriptives": {c: _describe(table[:, i]) for i, c in enumerate(conditions)},
    }


def _between(
    per_unit: pd.DataFrame, conditions: Sequence[str], where: str, warn: Any
) -> dict[str, Any]:
    """Kruskal-Wallis + pairwise Mann-Whitney, one value per session in its condition."""
    groups = {
        c: per_unit.loc[per_unit["condition"] == c, "errors"].to_numpy(dtype=float)
        for c in conditions
    }
    return {
        "kruskal": kruskal(groups, f"{where} kruskal", warn),
        "pairwise": mann_whitney_pairwise(groups, conditions, f"{where} mann-whitney", warn),
        "descriptives": {c: _describe(v) for c, v in groups.items()},
    }


def rank_tests(
    units: pd.DataFrame, design: Design, mazes: Sequence[str], warn: Any
) -> tuple[dict[str, Any], dict[str, Any]]:
    conditions = list(design.conditions)
    units = units[units["condition"].isin(conditions)]
    test = _within if design.kind == "within" else _between
    mixed = units.groupby("session_id")["condition"].nunique()
    if design.kind == "between" and (mixed > 1).any():
        sid = mixed[mixed > 1].index[0]
        why = f"a between-subject design, but session {sid} has {mixed[sid]} conditions"
        return {"error": why}, {m: {"error": why} for m in mazes}
    overall = test(concat_units(units, mazes), conditions, "overall", warn)
    overall["mazes"] = list(mazes)
    per_maze = {m: test(units[units["maze"] == m], conditions, f"maze {m}", warn) for m in mazes}
    return overall, per_maze


# ---- everything ----------------------------------------------------------------------------


def compute_statistics(
    predictions: pd.DataFrame | Iterable[Mapping[str, Any]],
    design: Design,
    expectations: Mapping[str, Mapping[str, Mapping[str, Any]]] | None = None,
    *,
    exclude_first_step: bool = True,
    seed: int = 0,
    n_resamples: int = 9999,
    bootstrap_method: str = "BCa",
    min_cell_visits: int = 1,
    mixed_models: bool = True,
) -> dict[str, Any]:
    """`analysis.json` `statistics`: the rank tests on per-participant error counts (overall and
    per maze), the mixed models, the humans against the model, the bootstrap CIs of Table 1.
    scipy's and statsmodels' warnings are collected in `warnings`."""
    frame = prediction_frame(predictions)
    notes: list[str] = []
    warn = notes.append
    mazes = maze_list(design, frame)
    units = unit_summaries(frame, exclude_first_step)
    overall, per_maze = rank_tests(units, design, mazes, warn)
    counted = counted_predictions(frame, exclude_first_step)
    counted = counted[counted["condition"].isin(design.conditions)]
    out: dict[str, Any] = {
        "design": design.kind,
        "conditions": [{"name": c, "label": design.label(c)} for c in design.conditions],
        "exclude_first_step": exclude_first_step,
        "measure": "errors per participant over counted steps",
        "overall": overall,
        "mazes": per_maze,
    }
    if mixed_models:
        out["mixed_models"] = {
            "correct": mixed_logistic(counted, design.conditions, seed=seed),
            "log_rt": mixed_log_rt(counted, design.conditions),
        }
    if expectations is not None:
        out["human_vs_model"] = human_vs_model(
            frame,
            expectations,
            design,
            exclude_first_step=exclude_first_step,
            min_cell_visits=min_cell_visits,
            warn=warn,
        )
    out["bootstrap"] = bootstrap_table1(
        frame,
        design,
        exclude_first_step=exclude_first_step,
        seed=seed,
        n_resamples=n_resamples,
        method=bootstrap_method,
        warn=warn,
    )
    out["warnings"] = notes
    return out

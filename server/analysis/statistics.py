"""Inferential statistics of a prediction study, for `analysis.json` under `statistics`.

Input: the long table of included test-phase predictions (one row per prediction; the columns
of `PREDICTION_COLUMNS`, `policy` accepted for `condition` as the export names it), a `Design`
(within or between subjects, the ordered conditions and their labels, the test mazes) and,
optionally, the model's expectations (`model_expectations`). Output: a JSON-ready dict (no NaN,
finite floats). Pure: no database, no web. Definitions in docs/analysis.md, "Statistics".
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import pandas as pd
from scipy import stats

from server.analysis.mixed_models import mixed_log_rt, mixed_logistic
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


class ExpectationProvider(Protocol):
    """What model_expectations reads (server.study.runtime.StudyRuntime has it)."""

    def model_err_p(self, maze: str, policy: str) -> float: ...

    def model_cell_error(self, maze: str, policy: str) -> Mapping[str, float]: ...


def model_expectations(
    provider: ExpectationProvider,
    conditions: Sequence[str],
    mazes: Sequence[str],
    starts: Mapping[str, str],
) -> dict[str, dict[str, dict[str, Any]]]:
    """{condition: {maze: {"err_p", "err_p_counted", "cell_error": {cell: p}}}}: the model
    observer's expected errors per trajectory (every step; and without the start cell's, to
    compare with counted steps) and its per-cell error probability. A pair the provider cannot
    answer (KeyError) is left out."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for condition in conditions:
        for maze in mazes:
            try:
                err_p = float(provider.model_err_p(maze, condition))
                cells = {
                    str(k): float(v) for k, v in provider.model_cell_error(maze, condition).items()
                }
            except KeyError:
                continue
            first = cells.get(starts.get(maze, ""), 0.0)
            out.setdefault(condition, {})[maze] = {
                "err_p": err_p,
                "err_p_counted": err_p - first,
                "cell_error": cells,
            }
    return out


# ---- the long table ------------------------------------------------------------------------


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
    out["state"] = df["state"].astype(str) if "state" in df.columns else out["cell"]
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


def _mazes(design: Design, frame: pd.DataFrame) -> list[str]:
    return list(design.mazes) or sorted(frame["maze"].unique().tolist())


def _concat_units(units: pd.DataFrame, mazes: Sequence[str]) -> pd.DataFrame:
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


# ---- rank tests ----------------------------------------------------------------------------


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


def _rank_tests(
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
    overall = test(_concat_units(units, mazes), conditions, "overall", warn)
    overall["mazes"] = list(mazes)
    per_maze = {m: test(units[units["maze"] == m], conditions, f"maze {m}", warn) for m in mazes}
    return overall, per_maze


# ---- human against model -------------------------------------------------------------------


def _spearman(x: Sequence[float], y: Sequence[float], where: str, warn: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"n": len(x), "statistic": None, "p": None}
    if len(x) < 3:
        out["error"] = f"needs at least 3 points, got {len(x)}"
    elif len(set(x)) < 2 or len(set(y)) < 2:
        out["error"] = "one of the two variables is constant (all ties)"
    else:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            res = stats.spearmanr(x, y)
        for w in caught:
            warn(f"{where}: {w.category.__name__}: {w.message}")
        out.update(statistic=finite(res.statistic), p=finite(res.pvalue))
    return out


def human_vs_model(
    frame: pd.DataFrame,
    expectations: Mapping[str, Mapping[str, Mapping[str, Any]]],
    design: Design,
    *,
    exclude_first_step: bool = True,
    min_cell_visits: int = 1,
    warn: Any = None,
) -> dict[str, Any]:
    """Spearman correlations of the humans with the model observer, per condition:
    `cells`: per-cell human error rate (#errors / #visits over counted steps, cells with at least
    min_cell_visits visits) against the model's cell_error, over every maze's cells, and per maze;
    `mazes`: per maze, mean err_h (Table 1) against err_p (err_p_counted when the first step is
    excluded), across mazes, per condition and pooled over conditions."""
    warn = warn or (lambda _: None)
    mazes = _mazes(design, frame)
    counted = counted_predictions(frame, exclude_first_step)
    agg = (
        counted.assign(wrong=~counted["correct"])
        .groupby(["condition", "maze", "cell"])["wrong"]
        .agg(["size", "sum"])
        .reset_index()
    )
    visits: dict[tuple[str, str], list[tuple[str, int, int]]] = {}
    for row in agg.itertuples(index=False):
        visits.setdefault((row.condition, row.maze), []).append(
            (str(row.cell), int(row.size), int(row.sum))
        )
    units = unit_summaries(frame, exclude_first_step)
    err_h = units.groupby(["condition", "maze"])["errors"].mean()
    err_key = "err_p_counted" if exclude_first_step else "err_p"
    cells_out: dict[str, Any] = {}
    mazes_out: dict[str, Any] = {}
    pooled_h: list[float] = []
    pooled_p: list[float] = []
    for c in design.conditions:
        model_c = expectations.get(c, {})
        xs: list[float] = []
        ys: list[float] = []
        by_maze: dict[str, Any] = {}
        for m in mazes:
            cell_error = model_c.get(m, {}).get("cell_error", {})
            mx: list[float] = []
            my: list[float] = []
            for cell, n, wrong in visits.get((c, m), []):
                if n >= min_cell_visits and cell in cell_error:
                    mx.append(wrong / n)
                    my.append(float(cell_error[cell]))
            by_maze[m] = _spearman(mx, my, f"cells {c} {m}", warn)
            xs += mx
            ys += my
        cells_out[c] = _spearman(xs, ys, f"cells {c}", warn) | {"mazes": by_maze}
        points = [
            {"maze": m, "err_h": float(err_h[(c, m)]), "err_p": float(model_c[m][err_key])}
            for m in mazes
            if (c, m) in err_h.index and m in model_c
        ]
        pooled_h += [p["err_h"] for p in points]
        pooled_p += [p["err_p"] for p in points]
        mazes_out[c] = _spearman(
            [p["err_h"] for p in points], [p["err_p"] for p in points], f"mazes {c}", warn
        ) | {"points": points}
    mazes_out["pooled"] = _spearman(pooled_h, pooled_p, "mazes pooled", warn)
    return {
        "err_p": err_key,
        "min_cell_visits": min_cell_visits,
        "cells": cells_out,
        "mazes": mazes_out,
    }


# ---- bootstrap CIs of Table 1 ---------------------------------------------------------------


def _ratio(sums: np.ndarray, counts: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.sum(sums, axis=axis) / np.sum(counts, axis=axis)


def _ci(
    samples: tuple[np.ndarray, ...],
    statistic: Any,
    point: float | None,
    rng: np.random.Generator,
    settings: Mapping[str, Any],
    where: str,
    warn: Any,
) -> dict[str, Any]:
    n = int(samples[0].size)
    out: dict[str, Any] = {"mean": finite(point), "ci_low": None, "ci_high": None}
    if n < 2 or point is None:
        out["error"] = f"needs at least 2 participants, got {n}"
        return out
    per_unit = samples[0] / samples[1] if len(samples) == 2 else samples[0]
    if np.all(per_unit == per_unit[0]):
        # Every resample has the same statistic: the interval is the point (scipy's BCa would
        # divide by zero here).
        out.update(ci_low=point, ci_high=point)
        return out
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = stats.bootstrap(
            samples,
            statistic,
            n_resamples=settings["n_resamples"],
            confidence_level=settings["confidence_level"],
            method=settings["method"],
            paired=len(samples) > 1,
            vectorized=True,
            rng=rng,
        )
    for w in caught:
        warn(f"bootstrap {where}: {w.category.__name__}: {w.message}")
    lo, hi = finite(res.confidence_interval.low), finite(res.confidence_interval.high)
    out.update(ci_low=lo, ci_high=hi)
    if lo is None or hi is None:
        out["error"] = "the bootstrap interval is undefined (degenerate resamples)"
    return out


def bootstrap_table1(
    frame: pd.DataFrame,
    design: Design,
    *,
    exclude_first_step: bool = True,
    seed: int = 0,
    n_resamples: int = 9999,
    method: str = "BCa",
    confidence_level: float = 0.95,
    warn: Any = None,
) -> dict[str, Any]:
    """Bootstrap CIs (scipy.stats.bootstrap, participants resampled) of every Table 1 mean:
    err_h and rt_ms per condition x maze, then the ⊕ row (sessions with every maze: total errors;
    the pooled RT mean, resampled as (RT sum, steps) pairs). One generator seeded with `seed`
    runs through the rows in order, so a rerun gives the same intervals."""
    warn = warn or (lambda _: None)
    settings = {
        "n_resamples": int(n_resamples),
        "method": method,
        "confidence_level": float(confidence_level),
    }
    rng = np.random.default_rng(seed)
    units = unit_summaries(frame, exclude_first_step)
    mazes = _mazes(design, frame)
    concat = _concat_units(units, mazes)
    rows = []
    for c in design.conditions:
        for m in [*mazes, CONCAT]:
            if m == CONCAT:
                sel = concat[concat["condition"] == c]
                errs = sel["errors"].to_numpy(dtype=float)
                pos = sel[sel["steps"] > 0]
                rt_samples = (pos["rt_sum"].to_numpy(float), pos["steps"].to_numpy(float))
                rt_point = float(_ratio(*rt_samples)) if len(pos) else None
                rt_stat: Any = _ratio
            else:
                sel = units[(units["condition"] == c) & (units["maze"] == m)]
                errs = sel["errors"].to_numpy(dtype=float)
                rts = sel["rt_mean"].dropna().to_numpy(dtype=float)
                rt_samples = (rts,)
                rt_point = float(rts.mean()) if rts.size else None
                rt_stat = np.mean
            err_point = float(errs.mean()) if errs.size else None
            where = f"{c} {m}"
            rows.append(
                {
                    "condition": c,
                    "maze": m,
                    "n": int(errs.size),
                    "err_h": _ci((errs,), np.mean, err_point, rng, settings, where, warn),
                    "rt_ms": _ci(rt_samples, rt_stat, rt_point, rng, settings, where, warn),
                }
            )
    return {"seed": int(seed), **settings, "resampled": "participants", "rows": rows}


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
    mazes = _mazes(design, frame)
    units = unit_summaries(frame, exclude_first_step)
    overall, per_maze = _rank_tests(units, design, mazes, warn)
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

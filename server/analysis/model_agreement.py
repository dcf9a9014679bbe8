"""The humans against the model observer (Spearman correlations, scipy): per-cell error rates
against the model's per-cell expected error, and per-maze err_h against err_p; and the mapping
of the model's expectations these read (`model_expectations`, built from the study runtime)."""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import pandas as pd
from scipy import stats

from server.analysis.long_table import Design, counted_predictions, maze_list, unit_summaries
from server.analysis.nonparametric import finite

__all__ = ["ExpectationProvider", "human_vs_model", "model_expectations"]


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
    mazes = maze_list(design, frame)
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
        pairs = [
            (m, float(err_h[(c, m)]), float(model_c[m][err_key]))
            for m in mazes
            if (c, m) in err_h.index and m in model_c
        ]
        hs, ps = [h for _, h, _ in pairs], [p for _, _, p in pairs]
        pooled_h += hs
        pooled_p += ps
        points = [{"maze": m, "err_h": h, "err_p": p} for m, h, p in pairs]
        mazes_out[c] = _spearman(hs, ps, f"mazes {c}", warn) | {"points": points}
    mazes_out["pooled"] = _spearman(pooled_h, pooled_p, "mazes pooled", warn)
    return {
        "err_p": err_key,
        "min_cell_visits": min_cell_visits,
        "cells": cells_out,
        "mazes": mazes_out,
    }

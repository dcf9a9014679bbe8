"""Bootstrap confidence intervals (scipy.stats.bootstrap, participants resampled, seeded) of
every Table 1 mean: err_h and rt_ms per condition x maze and the ⊕ row."""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from server.analysis.long_table import CONCAT, Design, concat_units, maze_list, unit_summaries
from server.analysis.nonparametric import finite

__all__ = ["bootstrap_table1"]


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
    mazes = maze_list(design, frame)
    concat = concat_units(units, mazes)
    rows = []
    for c in design.conditions:
        for m in [*mazes, CONCAT]:
            if m == CONCAT:
                sel = concat[concat["condition"] == c]
                errs = sel["errors"].to_numpy(dtype=float)
                pos = sel[sel["steps"] > 0]
                rt_samples: tuple[np.ndarray, ...] = (
                    pos["rt_sum"].to_numpy(float),
                    pos["steps"].to_numpy(float),
                )
                rt_point = float(rt_samples[0].sum() / rt_samples[1].sum()) if len(pos) else None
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

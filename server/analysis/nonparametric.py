"""Rank tests on per-participant error counts (scipy.stats), their effect sizes and Holm's
correction (statsmodels): Friedman + Wilcoxon signed-rank for within-subject designs,
Kruskal-Wallis + Mann-Whitney U for between-subject designs.

Every result is a JSON-ready dict; degenerate data (too few participants, every value tied) gives
`{"error": "..."}` beside the usual keys instead of raising. Effect sizes are formulas over the
test statistics (Kendall's W, epsilon squared, rank-biserial correlations); every distribution
and p-value is scipy's. Definitions in docs/analysis.md, "Statistics".
"""

from __future__ import annotations

import gc
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from itertools import combinations
from typing import Any

import numpy as np
from scipy import stats
from statsmodels.stats.multitest import multipletests

__all__ = [
    "finite",
    "friedman",
    "holm",
    "kruskal",
    "mann_whitney_pairwise",
    "matched_pairs_rank_biserial",
    "rank_biserial_u",
    "wilcoxon_pairwise",
]

WarningSink = Callable[[str], None]


def finite(x: Any) -> float | None:
    """A JSON-ready float: None for None, NaN and infinities."""
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


def _ignore(_: str) -> None:
    return None


def _call(fn: Callable[[], Any], where: str, sink: WarningSink) -> Any:
    """Run a scipy call, passing its warnings (e.g. 'exact p-value not possible with ties') to
    the sink with where they came from: the suite runs with warnings as errors, and a
    researcher should read them beside the result, not in a log."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = fn()
    for w in caught:
        sink(f"{where}: {w.category.__name__}: {w.message}")
    return result


def holm(pvalues: Sequence[float | None]) -> list[float | None]:
    """Holm's step-down adjustment (statsmodels multipletests), None entries left out and kept."""
    idx = [i for i, p in enumerate(pvalues) if p is not None]
    out: list[float | None] = [None] * len(pvalues)
    if idx:
        # statsmodels' Holm branch calls gc.collect(), a full collection that costs ~0.1-1 s
        # with a large analysis in memory; frozen objects are skipped by it (and unfrozen
        # right after, so nothing is kept that would otherwise be freed).
        gc.freeze()
        try:
            _, adjusted, _, _ = multipletests([pvalues[i] for i in idx], method="holm")
        finally:
            gc.unfreeze()
        for i, q in zip(idx, adjusted, strict=True):
            out[i] = finite(q)
    return out


# ---- within-subject ------------------------------------------------------------------------


def friedman(
    table: np.ndarray, where: str = "friedman", warn: WarningSink = _ignore
) -> dict[str, Any]:
    """Friedman's test over a (participants, conditions) table of complete rows.

    Kendall's W = chi2_F / (n (k - 1)), with scipy's tie-corrected chi2_F (so W is tie-corrected).
    """
    n, k = table.shape
    out: dict[str, Any] = {"n": int(n), "k": int(k), "statistic": None, "df": None, "p": None}
    out["kendall_w"] = None
    if k < 3:
        out["error"] = f"Friedman's test needs at least 3 conditions, the design has {k}"
    elif n < 2:
        out["error"] = (
            f"Friedman's test needs at least 2 participants with every condition, got {n}"
        )
    elif np.all(table == table[:, :1]):
        out["error"] = "every participant has the same value in every condition (all ties)"
    else:
        res = _call(lambda: stats.friedmanchisquare(*table.T), where, warn)
        chi2 = finite(res.statistic)
        out.update(statistic=chi2, df=k - 1, p=finite(res.pvalue))
        out["kendall_w"] = None if chi2 is None else chi2 / (n * (k - 1))
    return out


def matched_pairs_rank_biserial(a: np.ndarray, b: np.ndarray) -> float | None:
    """(R+ - R-) / (R+ + R-) over the nonzero differences a - b, ranked by |a - b| with average
    ranks (Kerby 2014); the same zeros Wilcoxon's default (zero_method='wilcox') drops.
    Positive: a tends to be larger."""
    d = np.asarray(a, float) - np.asarray(b, float)
    d = d[d != 0]
    if d.size == 0:
        return None
    ranks = stats.rankdata(np.abs(d))
    return float((ranks[d > 0].sum() - ranks[d < 0].sum()) / ranks.sum())


def wilcoxon_pairwise(
    table: np.ndarray,
    conditions: Sequence[str],
    where: str = "wilcoxon",
    warn: WarningSink = _ignore,
) -> list[dict[str, Any]]:
    """Wilcoxon signed-rank for every pair of columns (conditions in their order), Holm-adjusted
    over the pairs; effect_size = the matched-pairs rank-biserial correlation of a - b."""
    rows: list[dict[str, Any]] = []
    n = int(table.shape[0])
    for i, j in combinations(range(len(conditions)), 2):
        a, b = conditions[i], conditions[j]
        row: dict[str, Any] = {"a": a, "b": b, "n": n, "statistic": None, "p": None}
        row.update(p_holm=None, effect_size=None)
        x, y = table[:, i], table[:, j]
        if n < 2:
            row["error"] = f"needs at least 2 participants with both conditions, got {n}"
        elif np.all(x == y):
            row["error"] = "every difference is zero (all ties)"
        else:
            res = _call(partial(stats.wilcoxon, x, y), f"{where} {a} vs {b}", warn)
            row.update(statistic=finite(res.statistic), p=finite(res.pvalue))
            row["effect_size"] = matched_pairs_rank_biserial(x, y)
        rows.append(row)
    for row, q in zip(rows, holm([r["p"] for r in rows]), strict=True):
        row["p_holm"] = q
    return rows


# ---- between-subject -----------------------------------------------------------------------


def kruskal(
    groups: Mapping[str, Sequence[float]], where: str = "kruskal", warn: WarningSink = _ignore
) -> dict[str, Any]:
    """Kruskal-Wallis H over the conditions' groups (tie-corrected, scipy); effect size
    epsilon^2 = H (n + 1) / (n^2 - 1) = H / (n - 1) (Tomczak & Tomczak 2014)."""
    values = [np.asarray(v, float) for v in groups.values()]
    n = int(sum(v.size for v in values))
    k = len(values)
    out: dict[str, Any] = {"n": n, "k": k, "statistic": None, "df": None, "p": None}
    out["epsilon_squared"] = None
    out["group_n"] = {c: len(v) for c, v in groups.items()}
    nonempty = [v for v in values if v.size]
    if k < 2 or len(nonempty) < 2:
        out["error"] = f"needs at least 2 conditions with data, got {len(nonempty)}"
    elif n < 3:
        out["error"] = f"needs at least 3 participants in all, got {n}"
    elif np.unique(np.concatenate(nonempty)).size == 1:
        out["error"] = "every participant has the same value (all ties)"
    else:
        res = _call(lambda: stats.kruskal(*nonempty), where, warn)
        h = finite(res.statistic)
        out.update(statistic=h, df=len(nonempty) - 1, p=finite(res.pvalue))
        out["epsilon_squared"] = None if h is None else h / (n - 1)
    return out


def rank_biserial_u(u_a: float, n_a: int, n_b: int) -> float:
    """Rank-biserial correlation from U of sample a: 2 U_a / (n_a n_b) - 1 (positive: a tends to
    be larger), Wendt's formula."""
    return 2.0 * u_a / (n_a * n_b) - 1.0


def mann_whitney_pairwise(
    groups: Mapping[str, Sequence[float]],
    conditions: Sequence[str],
    where: str = "mann-whitney",
    warn: WarningSink = _ignore,
) -> list[dict[str, Any]]:
    """Two-sided Mann-Whitney U for every pair of conditions, Holm-adjusted over the pairs;
    statistic = U of a (scipy's U1), effect_size = its rank-biserial correlation."""
    rows: list[dict[str, Any]] = []
    for a, b in combinations(conditions, 2):
        x = np.asarray(groups.get(a, ()), float)
        y = np.asarray(groups.get(b, ()), float)
        row: dict[str, Any] = {"a": a, "b": b, "n": int(x.size + y.size), "statistic": None}
        row.update(p=None, p_holm=None, effect_size=None, n_a=int(x.size), n_b=int(y.size))
        if x.size < 1 or y.size < 1 or x.size + y.size < 3:
            row["error"] = f"needs participants in both conditions (got {x.size} and {y.size})"
        elif np.unique(np.concatenate([x, y])).size == 1:
            row["error"] = "every participant has the same value (all ties)"
        else:
            test = partial(stats.mannwhitneyu, x, y, alternative="two-sided")
            res = _call(test, f"{where} {a} vs {b}", warn)
            row.update(statistic=finite(res.statistic), p=finite(res.pvalue))
            row["effect_size"] = rank_biserial_u(float(res.statistic), int(x.size), int(y.size))
        rows.append(row)
    for row, q in zip(rows, holm([r["p"] for r in rows]), strict=True):
        row["p_holm"] = q
    return rows

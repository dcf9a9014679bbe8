"""The statistics and observer-model sections of an analysis as flat rows: what the page shows
and what the downloads and `--out` write as CSV, so the two never differ.

Read from the documented keys only (docs/analysis.md, "Statistics" and "Observer models"); a
section that is absent gives no table, a test that could not run gives a row with its `error`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from server.analysis.labels import label_of

Rows = list[dict[str, Any]]
RANK_TESTS = ("friedman", "kruskal")


def _scopes(stats: Mapping[str, Any]) -> list[tuple[str, Mapping[str, Any]]]:
    out: list[tuple[str, Mapping[str, Any]]] = []
    if isinstance(stats.get("overall"), Mapping):
        out.append(("overall", stats["overall"]))
    for maze, section in (stats.get("mazes") or {}).items():
        if isinstance(section, Mapping):
            out.append((str(maze), section))
    return out


def rank_test_rows(stats: Mapping[str, Any]) -> Rows:
    """One row per scope (overall, each maze): the omnibus test, n, statistic, p."""
    rows: Rows = []
    for scope, section in _scopes(stats):
        if section.get("error"):
            rows.append({"scope": scope, "test": None, "error": section["error"]})
        for test in RANK_TESTS:
            r = section.get(test)
            if isinstance(r, Mapping):
                rows.append(
                    {
                        "scope": scope,
                        "test": test,
                        "n": r.get("n"),
                        "statistic": r.get("statistic"),
                        "df": r.get("df"),
                        "p": r.get("p"),
                        "kendall_w": r.get("kendall_w"),
                        "error": r.get("error"),
                    }
                )
    return rows


def pairwise_rows(stats: Mapping[str, Any], labels: Mapping[str, str]) -> Rows:
    """One row per scope and pair: n, statistic, p, Holm-adjusted p, effect size."""
    rows: Rows = []
    test = "wilcoxon" if stats.get("design", "within") == "within" else "mann-whitney"
    for scope, section in _scopes(stats):
        for r in section.get("pairwise") or []:
            rows.append(
                {
                    "scope": scope,
                    "test": test,
                    "a": r.get("a"),
                    "b": r.get("b"),
                    "a_label": label_of(labels, str(r.get("a"))),
                    "b_label": label_of(labels, str(r.get("b"))),
                    "n": r.get("n"),
                    "statistic": r.get("statistic"),
                    "p": r.get("p"),
                    "p_holm": r.get("p_holm"),
                    "effect_size": r.get("effect_size"),
                }
            )
    return rows


def mixed_model_rows(stats: Mapping[str, Any], labels: Mapping[str, str]) -> Rows:
    """One row per model and coefficient: estimate, SE, 95% CI (and the ratio scale)."""
    rows: Rows = []
    for model, fit in (stats.get("mixed_models") or {}).items():
        if not isinstance(fit, Mapping):
            continue
        if fit.get("error") and not fit.get("coefficients"):
            rows.append({"model": model, "term": None, "error": fit["error"]})
        for c in fit.get("coefficients") or []:
            cond = c.get("condition")
            rows.append(
                {
                    "model": model,
                    "term": c.get("term"),
                    "condition": cond,
                    "label": label_of(labels, str(cond)) if cond else "(intercept)",
                    "reference": fit.get("reference"),
                    "estimate": c.get("estimate"),
                    "se": c.get("se"),
                    "ci_low": c.get("ci_low"),
                    "ci_high": c.get("ci_high"),
                    "ratio": c.get("odds_ratio", c.get("ratio")),
                    "ratio_ci_low": c.get("odds_ratio_ci_low", c.get("ratio_ci_low")),
                    "ratio_ci_high": c.get("odds_ratio_ci_high", c.get("ratio_ci_high")),
                    "p": c.get("p"),
                    "n_obs": fit.get("n_obs"),
                    "error": fit.get("error"),
                }
            )
    return rows


def human_model_rows(stats: Mapping[str, Any], labels: Mapping[str, str]) -> Rows:
    """Per condition: Spearman rho of human vs model error over cells, and over mazes."""
    rows: Rows = []
    hvm = stats.get("human_vs_model") or {}
    for level in ("cells", "mazes"):
        for cond, r in (hvm.get(level) or {}).items():
            if isinstance(r, Mapping):
                rows.append(
                    {
                        "level": level,
                        "condition": cond,
                        "label": label_of(labels, str(cond)),
                        "n": r.get("n"),
                        "rho": r.get("statistic"),
                        "p": r.get("p"),
                    }
                )
    return rows


def bootstrap_rows(stats: Mapping[str, Any], labels: Mapping[str, str]) -> Rows:
    """Table 1's means with their bootstrap 95% CIs, and the seed they were drawn with."""
    boot = stats.get("bootstrap") or {}
    rows: Rows = []
    for r in boot.get("rows") or []:
        row = {
            "condition": r.get("condition"),
            "label": label_of(labels, str(r.get("condition"))),
            "maze": r.get("maze"),
            "n": r.get("n"),
        }
        for measure in ("err_h", "rt_ms"):
            m = r.get(measure) or {}
            row |= {
                measure: m.get("mean"),
                f"{measure}_ci_low": m.get("ci_low"),
                f"{measure}_ci_high": m.get("ci_high"),
            }
        rows.append(row | {"seed": boot.get("seed")})
    return rows


def observer_rows(obs: Mapping[str, Any]) -> Rows:
    """Every fit (pooled, per condition, per participant) and model: loglik, AIC, BIC, its
    parameters, and whether it is that fit's best model by AIC."""
    fits: list[tuple[str, str, Mapping[str, Any]]] = []
    if isinstance(obs.get("pooled"), Mapping):
        fits.append(("pooled", "", obs["pooled"]))
    for cond, fit in (obs.get("conditions") or {}).items():
        fits.append(("condition", str(cond), fit))
    for sid, fit in (obs.get("participants") or {}).items():
        fits.append(("participant", str(sid), fit))
    rows: Rows = []
    for scope, who, fit in fits:
        for model, m in (fit.get("models") or {}).items():
            params = {
                k: v
                for k, v in m.items()
                if k not in ("loglik", "aic", "bic", "n_params") and not isinstance(v, dict)
            }
            rows.append(
                {
                    "scope": scope,
                    "id": who,
                    "model": model,
                    "n": fit.get("n"),
                    "loglik": m.get("loglik"),
                    "aic": m.get("aic"),
                    "bic": m.get("bic"),
                    "best_aic": fit.get("best") == model,
                    **params,
                }
            )
    return rows


def section_tables(result: Mapping[str, Any], labels: Mapping[str, str]) -> dict[str, Rows]:
    """name -> rows for the statistics and observer-model sections present in the analysis."""
    out: dict[str, Rows] = {}
    stats = result.get("statistics")
    if isinstance(stats, Mapping):
        for name, rows in (
            ("statistics_rank_tests", rank_test_rows(stats)),
            ("statistics_pairwise", pairwise_rows(stats, labels)),
            ("statistics_mixed_models", mixed_model_rows(stats, labels)),
            ("statistics_human_vs_model", human_model_rows(stats, labels)),
            ("statistics_bootstrap", bootstrap_rows(stats, labels)),
        ):
            if rows:
                out[name] = rows
    obs = result.get("observer_models")
    if isinstance(obs, Mapping):
        rows = observer_rows(obs)
        if rows:
            out["observer_models"] = rows
    return out

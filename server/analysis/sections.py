"""The analysis's extra sections (pipeline.EXTRA_SECTIONS): the statistics and the observer
models, each a pure function of the included test-phase rows and the ExtrasContext."""

from __future__ import annotations

from typing import Any

from server.analysis.context import ExtrasContext
from server.analysis.dataset import Row
from server.analysis.model_agreement import model_expectations
from server.analysis.observers import fit_observer_models, observer_inputs_from_runtime
from server.analysis.statistics import Design, compute_statistics
from solver import DEFAULT_LABELS


def statistics_section(rows: list[Row], ctx: ExtrasContext) -> dict[str, Any]:
    """Rank tests, mixed models, human against model and bootstrap CIs (docs/analysis.md):
    within-subject tests for a within design, between-subject (group) tests for a between one;
    a mixed design's groups each within, over the sessions of that group."""
    if ctx.design == "mixed":
        by_session: dict[str, set[str]] = {}
        for r in rows:
            by_session.setdefault(str(r["session_id"]), set()).add(str(r["condition"]))
        groups = []
        for group in ctx.groups:
            members = {sid for sid, seen in by_session.items() if seen == set(group)}
            sel = [r for r in rows if str(r["session_id"]) in members]
            result = _statistics(sel, ctx, "within", tuple(group))
            groups.append({"conditions": list(group), "sessions": len(members), **result})
        return {"design": "mixed", "groups": groups}
    kind = "between" if ctx.design == "between" else "within"
    return _statistics(rows, ctx, kind, tuple(ctx.policies))


def _statistics(
    rows: list[Row], ctx: ExtrasContext, kind: str, conditions: tuple[str, ...]
) -> dict[str, Any]:
    labels = {p: ctx.labels.get(p, DEFAULT_LABELS.get(p, p)) for p in conditions}
    design = Design(kind, conditions, labels, ctx.mazes)
    expectations = (
        None
        if ctx.model is None
        else model_expectations(ctx.model, conditions, ctx.mazes, ctx.starts)
    )
    return compute_statistics(
        rows,
        design,
        expectations,
        exclude_first_step=ctx.options.exclude_first_step,
        seed=ctx.options.bootstrap_seed,
        mixed_models=ctx.options.mixed_models,
    )


def observer_models_section(rows: list[Row], ctx: ExtrasContext) -> dict[str, Any]:
    """The four observer models fitted per participant and pooled (docs/analysis.md)."""
    if ctx.model is None or not hasattr(ctx.model, "solutions"):
        return {"error": "no solved study model to fit the observer models against"}
    return fit_observer_models(
        rows,
        observer_inputs_from_runtime(ctx.model),  # type: ignore[arg-type]
        conditions=ctx.policies,
        exclude_first_step=ctx.options.exclude_first_step,
    )

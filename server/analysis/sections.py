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
    """Rank tests, mixed models, human against model and bootstrap CIs (docs/analysis.md)."""
    labels = {p: DEFAULT_LABELS.get(p, p) for p in ctx.policies}
    design = Design("within", ctx.policies, labels, ctx.mazes)
    expectations = (
        None
        if ctx.model is None
        else model_expectations(ctx.model, ctx.policies, ctx.mazes, ctx.starts)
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

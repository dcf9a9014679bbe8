"""The one analysis pipeline, shared by the server (analysis.json, the analysis page) and the
offline command (`python -m server.analysis BUNDLE.zip`):

    Dataset (rows) + solved study -> the sessions in scope -> exclusion rules -> the paper's
    tables and heatmaps -> the included-rows table -> extras(...) (statistics, observer models).

Everything from the Dataset on is pure: no database, no web, no clock but the generated_at stamp.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

from server.analysis.context import ExtrasContext
from server.analysis.dataset import AnalysisRows, Dataset, Row, analysis_rows, included_rows
from server.analysis.exclusions import (
    EventRow,
    Exclusions,
    ManualState,
    evaluate,
    mark_hidden_steps,
)
from server.analysis.paper import (
    TABLE_POLICIES,
    AnalysisOptions,
    ModelProvider,
    QuestionnaireRow,
    RankingRow,
    TrajectoryRow,
    heatmap_cells,
    questionnaire_summary,
    ranking_tables,
    table1,
)
from server.analysis.sections import observer_models_section, statistics_section
from server.clock import iso, utcnow

if TYPE_CHECKING:
    from server.study.runtime import StudyRuntime


# An extra section: a pure function of the included test-phase predictions (dataset.py
# `included_rows`: session_id, participant_id, condition/policy, bias_order, maze, block,
# maze_position, step, cell, robot_action, previous_robot_action, predicted_action, correct,
# rt_ms, first_step) and the context, whose JSON-ready result goes into the analysis under its
# name: server/analysis/sections.py (statistics, observer models).
ExtraSection = Callable[[list[Row], ExtrasContext], Any]


EXTRA_SECTIONS: tuple[tuple[str, ExtraSection], ...] = (
    ("statistics", statistics_section),
    ("observer_models", observer_models_section),
)


def extras(
    included: list[Row],
    context: ExtrasContext,
    sections: Sequence[tuple[str, ExtraSection]] | None = None,
) -> dict[str, Any]:
    """Every extra section over the included rows: {name: result}."""
    chosen = EXTRA_SECTIONS if sections is None else sections
    return {name: fn(included, context) for name, fn in chosen}


def analyze(
    trajectories: Sequence[TrajectoryRow],
    questionnaires: Sequence[QuestionnaireRow],
    rankings: Sequence[RankingRow],
    *,
    model: ModelProvider | None,
    mazes: Sequence[str],
    goals: Mapping[str, Sequence[str]],
    starts: Mapping[str, str],
    options: AnalysisOptions,
    participant_ids: Mapping[str, str] | None = None,
    manual: Mapping[str, ManualState] | None = None,
    events: Iterable[EventRow] = (),
    sections: Sequence[tuple[str, ExtraSection]] | None = None,
) -> dict[str, Any]:
    """Apply the exclusion rules, then Table 1, heatmap cells, questionnaire, rankings, extras."""
    participant_ids = dict(participant_ids or {})
    for t in trajectories:
        participant_ids.setdefault(t.session_id, t.participant_id)
    test = [t for t in trajectories if t.maze in mazes]
    mark_hidden_steps(test, events)
    excl = evaluate(test, manual or {}, options, participant_ids)
    complete = [t for t in test if t.complete]
    included = [t for t in complete if t.session_id not in excl.excluded]
    result = paper_tables(
        included, questionnaires, rankings, excl, model, mazes, goals, starts, options
    )
    result["participants"] = participants_section(test, included, excl)
    context = ExtrasContext(
        model=model,
        options=options,
        mazes=tuple(mazes),
        policies=TABLE_POLICIES,
        result=result,
        starts=dict(starts),
    )
    result.update(
        extras(included_rows(included, {t.session_id for t in included}), context, sections)
    )
    return result


def paper_tables(
    included: Sequence[TrajectoryRow],
    questionnaires: Sequence[QuestionnaireRow],
    rankings: Sequence[RankingRow],
    excl: Exclusions,
    model: ModelProvider | None,
    mazes: Sequence[str],
    goals: Mapping[str, Sequence[str]],
    starts: Mapping[str, str],
    options: AnalysisOptions,
) -> dict[str, Any]:
    """Table 1 and the heatmaps over the included trajectories; the questionnaire and rankings of
    everyone but those the questionnaire rules exclude."""
    heatmaps = []
    for policy in TABLE_POLICIES:
        for maze in mazes:
            sel = [t for t in included if t.policy == policy and t.maze == maze]
            hm = heatmap_cells(sel, options)
            hm.update({"maze": maze, "policy": policy})
            if model is not None:
                try:
                    hm["model_cell_error"] = dict(model.model_cell_error(maze, policy))
                    hm["model_visits"] = dict(model.model_visits(maze, policy))
                except (KeyError, ValueError):
                    pass
            heatmaps.append(hm)
    kept_q = [q for q in questionnaires if q.session_id not in excl.questionnaire_excluded]
    kept_r = [r for r in rankings if r.session_id not in excl.questionnaire_excluded]
    return {
        "options": options.as_dict(),
        "table1": table1(included, model, mazes, goals, starts, options),
        "heatmaps": heatmaps,
        "questionnaire": questionnaire_summary(kept_q),
        "rankings": {
            "anticipation": ranking_tables(kept_r, "rank_anticipation"),
            "logic": ranking_tables(kept_r, "rank_logic"),
        },
    }


def participants_section(
    test: Sequence[TrajectoryRow], included: Sequence[TrajectoryRow], excl: Exclusions
) -> dict[str, Any]:
    return {
        "with_data": len(excl.means),
        "included": len({t.session_id for t in included}),
        "excluded": excl.entries,
        "rules": excl.rules,
        "overall_mean_rt_ms": excl.overall_mean,
        "overall_sd_rt_ms": excl.overall_sd,
        "threshold_ms": excl.threshold_ms,
        "incomplete_trajectories": sum(1 for t in test if not t.complete),
    }


def run(
    dataset: Dataset,
    runtime: StudyRuntime,
    options: AnalysisOptions,
    sections: Sequence[tuple[str, ExtraSection]] | None = None,
) -> dict[str, Any]:
    """The analysis of one study's dataset with its solved model: what analysis.json answers."""
    rows, events = analysis_rows(dataset, runtime.config_id, runtime.content_hash, options)
    mazes = list(runtime.test_mazes)
    result = analyze(
        rows.trajectories,
        rows.questionnaires,
        rows.rankings,
        model=runtime,
        mazes=mazes,
        goals={m: runtime.grids[m].goals for m in mazes},
        starts={m: runtime.grids[m].start for m in mazes},
        options=options,
        participant_ids=rows.participant_ids,
        manual=rows.manual,
        events=events,
        sections=sections,
    )
    result["participants"]["in_scope"] = len(rows.sessions)
    result["participants"]["left_out"] = rows.left_out
    result["study"] = {"config_id": runtime.config_id, "content_hash": runtime.content_hash}
    result["layouts"] = {m: list(runtime.grids[m].rows) for m in mazes}
    result["generated_at"] = iso(utcnow())
    return result


def exclusion_flags(
    dataset: Dataset,
    config_id: str,
    content_hash: str,
    options: AnalysisOptions,
    mazes: Sequence[str] | None = None,
) -> dict[str, list[str]]:
    """session_id -> the rules that exclude it (empty: included), for the exports' flags; over
    the given test mazes, by default every test maze in the data."""
    rows, events = analysis_rows(dataset, config_id, content_hash, options)
    test = [t for t in rows.trajectories if mazes is None or t.maze in mazes]
    mark_hidden_steps(test, events)
    excl = evaluate(test, rows.manual, options, rows.participant_ids)
    return {sid: excl.rules_of(sid) for sid in rows.sessions}


__all__ = [
    "EXTRA_SECTIONS",
    "AnalysisRows",
    "ExtraSection",
    "ExtrasContext",
    "analyze",
    "exclusion_flags",
    "extras",
    "run",
]

"""The one analysis pipeline, shared by the server (analysis.json, the analysis page) and the
offline command (`python -m server.analysis BUNDLE.zip`):

    Dataset (rows) + solved study -> the sessions in scope -> exclusion rules -> the paper's
    tables and heatmaps -> the included-rows table -> extras(...) (statistics, observer models).

Everything from the Dataset on is pure: no database, no web, no clock but the generated_at stamp.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from server.analysis.context import ExtrasContext
from server.analysis.dataset import AnalysisRows, Dataset, Row, analysis_rows, included_rows
from server.analysis.demographics import demographics
from server.analysis.exclusions import (
    EventRow,
    Exclusions,
    ManualState,
    evaluate,
    mark_hidden_steps,
)
from server.analysis.paper import (
    AnalysisOptions,
    ModelProvider,
    QuestionnaireRow,
    RankingRow,
    TrajectoryRow,
    conditions_of,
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


@dataclass(frozen=True)
class StudyDesign:
    """What the analysis is generic over, from the study config (the runtime): the conditions in
    the config's order with their labels, the questionnaire items, the design (within, between,
    mixed, with its groups) and the grid kind (maze, firefighter, oriented)."""

    conditions: tuple[str, ...]
    labels: Mapping[str, str] = field(default_factory=dict)
    items: tuple[str, ...] | None = None  # None: the items found in the rows
    design: str = "within"
    groups: tuple[tuple[str, ...], ...] = ()
    kind: str = "maze"

    def as_dict(self) -> dict[str, Any]:
        return {
            "design": self.design,
            "kind": self.kind,
            "conditions": [{"name": c, "label": self.labels.get(c, c)} for c in self.conditions],
            "groups": [list(g) for g in self.groups],
            "items": list(self.items) if self.items is not None else None,
        }


def study_design(runtime: StudyRuntime) -> StudyDesign:
    """The StudyDesign of a solved study."""
    study = runtime.config.study
    groups: tuple[tuple[str, ...], ...] = tuple(tuple(g) for g in study.groups)
    if study.design == "between":
        groups = tuple((c,) for c in runtime.policies)
    elif study.design == "within":
        groups = (tuple(runtime.policies),)
    return StudyDesign(
        conditions=tuple(runtime.policies),
        labels=runtime.labels,
        items=runtime.item_names,
        design=study.design,
        groups=groups,
        kind=runtime.kind,
    )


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
    finals: Sequence[Row] = (),
    design: StudyDesign | None = None,
) -> dict[str, Any]:
    """Apply the exclusion rules, then Table 1, heatmap cells, questionnaire, rankings,
    demographics, extras; over the design's conditions, labels and items (default: those the
    rows show, within)."""
    participant_ids = dict(participant_ids or {})
    for t in trajectories:
        participant_ids.setdefault(t.session_id, t.participant_id)
    test = [t for t in trajectories if t.maze in mazes]
    if design is None:
        found = tuple(conditions_of(test))
        design = StudyDesign(conditions=found, groups=(found,))
    mark_hidden_steps(test, events)
    excl = evaluate(test, manual or {}, options, participant_ids)
    complete = [t for t in test if t.complete]
    included = [t for t in complete if t.session_id not in excl.excluded]
    result = paper_tables(
        included, questionnaires, rankings, excl, model, mazes, goals, starts, options, design
    )
    result["participants"] = participants_section(test, included, excl)
    result["demographics"] = demographics(finals, {t.session_id for t in included})
    result["design"] = design.as_dict()
    result["design"]["participants"] = {
        c: len({t.session_id for t in included if t.policy == c}) for c in design.conditions
    }
    context = ExtrasContext(
        model=model,
        options=options,
        mazes=tuple(mazes),
        policies=design.conditions,
        result=result,
        starts=dict(starts),
        labels=dict(design.labels),
        design=design.design,
        groups=design.groups,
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
    design: StudyDesign | None = None,
) -> dict[str, Any]:
    """Table 1 and the heatmaps over the included trajectories; the questionnaire and rankings of
    everyone but those the questionnaire rules exclude. Conditions, labels and items are the
    design's; heatmaps are per condition x maze, and per tank state on firefighter grids;
    rankings count the sessions that ranked two robots or more (a between-subject session has
    one)."""
    if design is None:
        found = tuple(conditions_of(included))
        design = StudyDesign(conditions=found, groups=(found,))
    conditions, labels = design.conditions, dict(design.labels)
    tanks: tuple[str | None, ...] = ("empty", "full") if design.kind == "firefighter" else (None,)
    heatmaps = []
    for policy in conditions:
        for maze in mazes:
            sel = [t for t in included if t.policy == policy and t.maze == maze]
            for tank in tanks:
                hm = heatmap_cells(sel, options, tank=tank)
                hm.update({"maze": maze, "policy": policy, "label": labels.get(policy, policy)})
                if tank is not None:
                    hm["tank"] = tank
                if model is not None:
                    try:
                        errors, visits = cell_model(
                            model.model_cell_error(maze, policy),
                            model.model_visits(maze, policy),
                            tank,
                        )
                        hm["model_cell_error"], hm["model_visits"] = errors, visits
                    except (KeyError, ValueError):
                        pass
                heatmaps.append(hm)
    kept_q = [q for q in questionnaires if q.session_id not in excl.questionnaire_excluded]
    kept_r = [
        r
        for r in rankings
        if r.session_id not in excl.questionnaire_excluded and len(r.rank_anticipation) > 1
    ]
    return {
        "options": options.as_dict(),
        "table1": table1(included, model, mazes, goals, starts, options, conditions, labels),
        "heatmaps": heatmaps,
        "questionnaire": questionnaire_summary(kept_q, conditions, design.items, labels),
        "rankings": {
            "anticipation": ranking_tables(kept_r, "rank_anticipation", conditions),
            "logic": ranking_tables(kept_r, "rank_logic", conditions),
        },
    }


def cell_model(
    cell_error: Mapping[str, float], visits: Mapping[str, float], tank: str | None
) -> tuple[dict[str, float], dict[str, float]]:
    """The model's per-state numbers by cell, for a heatmap: a maze's as they are; a firefighter
    grid's states of one tank; an oriented grid's headings pooled, each cell's error weighted by
    the expected visits of each heading (the error of a visit to the cell)."""
    if all(":" not in k for k in cell_error):
        return dict(cell_error), dict(visits)
    err_sum: dict[str, float] = defaultdict(float)
    visit_sum: dict[str, float] = defaultdict(float)
    plain: dict[str, list[float]] = defaultdict(list)
    for key, err in cell_error.items():
        cell, _, suffix = key.partition(":")
        if tank is not None and suffix != tank:
            continue
        v = float(visits.get(key, 0.0))
        err_sum[cell] += v * float(err)
        visit_sum[cell] += v
        plain[cell].append(float(err))
    errors = {
        c: err_sum[c] / visit_sum[c] if visit_sum[c] > 0 else sum(plain[c]) / len(plain[c])
        for c in plain
    }
    return errors, dict(visit_sum)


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
    design = study_design(runtime)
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
        finals=rows.finals,
        design=design,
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
    entries = exclusion_entries(dataset, config_id, content_hash, options, mazes)
    return {sid: [e["rule"] for e in found] for sid, found in entries.items()}


def exclusion_entries(
    dataset: Dataset,
    config_id: str,
    content_hash: str,
    options: AnalysisOptions,
    mazes: Sequence[str] | None = None,
) -> dict[str, list[dict[str, Any]]]:
    """session_id (every session in scope) -> its participants.excluded entries (rule, reason,
    numbers): what the sessions list and the participant page show."""
    rows, events = analysis_rows(dataset, config_id, content_hash, options)
    test = [t for t in rows.trajectories if mazes is None or t.maze in mazes]
    mark_hidden_steps(test, events)
    excl = evaluate(test, rows.manual, options, rows.participant_ids)
    out: dict[str, list[dict[str, Any]]] = {sid: [] for sid in rows.sessions}
    for e in excl.entries:
        out.setdefault(e["session_id"], []).append(e)
    return out


__all__ = [
    "EXTRA_SECTIONS",
    "AnalysisRows",
    "StudyDesign",
    "ExtraSection",
    "ExtrasContext",
    "analyze",
    "exclusion_entries",
    "exclusion_flags",
    "extras",
    "run",
    "study_design",
]

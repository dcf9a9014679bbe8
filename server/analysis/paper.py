"""The paper's analysis of collected data: Table 1, heatmap cells, questionnaire, rankings.

Pure functions over plain rows (loaded by `server.admin.store.load_analysis_rows`) and a model
provider (the study runtime), so a constructed dataset can be checked by hand; no database, no
web. Definitions and the decisions they embody are in docs/analysis.md; the section names there
match the function names.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

# The paper's labels in its ranking tables (tab|prefBis): A = pi_mdps, B = pi_mdpb, C = pi_pred.
RANK_LABELS: dict[str, str] = {"mdp_s": "A", "mdp_b": "B", "pred_action": "C"}
TABLE_POLICIES: tuple[str, ...] = ("mdp_s", "mdp_b", "pred_action")
ITEMS: tuple[str, ...] = ("anticipation", "logic", "surprise")
REFLEX_MS = 150.0  # "reflex" responses (paper: Heatmaps of Reflex Responses)
RT_CAP_MS = 1000.0  # response-time heatmap cap; above it the cell is black
REFLEX_CAP = 0.5  # reflex-rate heatmap cap (50 %)


@dataclass(frozen=True)
class AnalysisOptions:
    """The paper's two exclusion rules, both configurable."""

    exclude_first_step: bool = True  # "the first response of each maze was removed"
    outlier_sd: float | None = 3.0  # participant mean RT > overall mean + k SD; None = off


@dataclass
class StepRow:
    step: int
    cell: str
    correct: bool
    rt_ms: float


@dataclass
class TrajectoryRow:
    """One test-phase trajectory of one session with its predictions (any order)."""

    session_id: str
    participant_id: str
    policy: str
    maze: str
    moves: int  # len(actions): the number of predictions a complete trajectory has
    steps: list[StepRow] = field(default_factory=list)
    bias_order: str | None = None

    @property
    def complete(self) -> bool:
        return len({s.step for s in self.steps}) >= self.moves

    def counted(self, options: AnalysisOptions) -> list[StepRow]:
        return [s for s in self.steps if not (options.exclude_first_step and s.step == 0)]


@dataclass
class QuestionnaireRow:
    session_id: str
    policy: str
    anticipation: int | None  # None: the study does not ask this item
    logic: int | None
    surprise: int | None


@dataclass
class RankingRow:
    """A final questionnaire's rankings already mapped from robot colors to policies, best first."""

    session_id: str
    rank_anticipation: list[str]
    rank_logic: list[str]


class ModelProvider(Protocol):
    """What the analysis needs from the study runtime (server.study.runtime.StudyRuntime)."""

    def model_err_p(self, maze: str, policy: str) -> float: ...

    def model_cell_error(self, maze: str, policy: str) -> Mapping[str, float]: ...

    def model_visits(self, maze: str, policy: str) -> Mapping[str, float]: ...


# ---- small statistics ----------------------------------------------------------------------


def mean(xs: Sequence[float]) -> float | None:
    return sum(xs) / len(xs) if xs else None


def sd(xs: Sequence[float]) -> float | None:
    """Sample standard deviation (n - 1); None below two values."""
    if len(xs) < 2:
        return None
    m = sum(xs) / len(xs)
    return math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))


def se(xs: Sequence[float]) -> float | None:
    s = sd(xs)
    return None if s is None else s / math.sqrt(len(xs))


# ---- exclusions -----------------------------------------------------------------------------


def participant_mean_rts(
    trajectories: Iterable[TrajectoryRow], options: AnalysisOptions
) -> dict[str, float]:
    """Mean RT of each session over all its counted steps of complete test trajectories."""
    sums: dict[str, list[float]] = defaultdict(list)
    for t in trajectories:
        if t.complete:
            sums[t.session_id].extend(s.rt_ms for s in t.counted(options))
    return {k: sum(v) / len(v) for k, v in sums.items() if v}


def rt_outliers(
    means: Mapping[str, float], k: float | None
) -> tuple[float | None, float | None, float | None, set[str]]:
    """(overall mean, SD, threshold, excluded ids): mean RT > mean + k SD of participant means.

    The overall mean and SD are over the participants' mean RTs, the outlier included (the paper
    removed one participant "as his response times were more than 3 SD above the overall mean").
    """
    values = list(means.values())
    m, s = mean(values), sd(values)
    if k is None or m is None or s is None:
        return m, s, None, set()
    threshold = m + k * s
    return m, s, threshold, {sid for sid, v in means.items() if v > threshold}


# ---- Table 1 --------------------------------------------------------------------------------


def _summary(xs: Sequence[float]) -> dict[str, Any]:
    return {"mean": mean(xs), "sd": sd(xs), "n": len(xs)}


def model_steps(model: ModelProvider, maze: str, policy: str, goals: Sequence[str]) -> float:
    """Counted steps per trajectory as the paper counts them: expected moves - 1.

    The runtime's model_steps if it has one; else expected visits summed over non-terminal cells
    (each move leaves one)."""
    direct = getattr(model, "model_steps", None)
    if callable(direct):
        return float(direct(maze, policy))
    visits = model.model_visits(maze, policy)
    return sum(v for c, v in visits.items() if c not in goals) - 1.0


def table1(
    trajectories: Sequence[TrajectoryRow],
    model: ModelProvider | None,
    mazes: Sequence[str],
    goals: Mapping[str, Sequence[str]],
    starts: Mapping[str, str],
    options: AnalysisOptions,
    policies: Sequence[str] = TABLE_POLICIES,
) -> list[dict[str, Any]]:
    """Rows per policy x maze then the concatenated row (maze "⊕"), from included trajectories.

    err_h: errors per trajectory over counted steps, mean +- SD over participants.
    rt_ms: each trajectory's mean RT over counted steps, mean +- SD over participants.
    err_p: the solver's -V(s0) (every step); err_p_counted subtracts the model's expected error at
    the first step (the start cell) when the first response is excluded, so it compares with err_h.
    """
    by_key: dict[tuple[str, str], list[TrajectoryRow]] = defaultdict(list)
    for t in trajectories:
        by_key[(t.policy, t.maze)].append(t)
    rows: list[dict[str, Any]] = []
    for policy in policies:
        concat_err: dict[str, float] = defaultdict(float)
        concat_rts: dict[str, list[float]] = defaultdict(list)
        concat_mazes: dict[str, int] = defaultdict(int)
        sum_steps = sum_err_p = sum_err_p_counted = 0.0
        model_ok = model is not None
        for maze in mazes:
            errs: list[float] = []
            rts: list[float] = []
            counted_steps: list[float] = []
            for t in by_key.get((policy, maze), []):
                counted = t.counted(options)
                errs.append(float(sum(1 for s in counted if not s.correct)))
                counted_steps.append(float(len(counted)))
                if counted:
                    rts.append(sum(s.rt_ms for s in counted) / len(counted))
                concat_err[t.session_id] += errs[-1]
                concat_rts[t.session_id].extend(s.rt_ms for s in counted)
                concat_mazes[t.session_id] += 1
            steps = err_p = err_p_counted = None
            if model is not None:
                try:
                    steps = model_steps(model, maze, policy, goals.get(maze, ()))
                    err_p = float(model.model_err_p(maze, policy))
                    first = model.model_cell_error(maze, policy).get(starts.get(maze, ""), 0.0)
                    err_p_counted = err_p - (first if options.exclude_first_step else 0.0)
                    sum_steps += steps
                    sum_err_p += err_p
                    sum_err_p_counted += err_p_counted
                except (KeyError, ValueError):
                    model_ok = False
            e, r = _summary(errs), _summary(rts)
            rows.append(
                {
                    "policy": policy,
                    "maze": maze,
                    "steps": steps,
                    "steps_observed": mean(counted_steps),
                    "err_p": err_p,
                    "err_p_counted": err_p_counted,
                    "err_h": e["mean"],
                    "err_h_sd": e["sd"],
                    "rt_ms": r["mean"],
                    "rt_ms_sd": r["sd"],
                    "n": e["n"],
                }
            )
        # ⊕: only participants with an included trajectory on every maze of this policy.
        full = [sid for sid, n in concat_mazes.items() if n == len(mazes)]
        totals = [concat_err[sid] for sid in full]
        pooled = [rt for sid in full for rt in concat_rts[sid]]
        per_participant_rt = [mean(concat_rts[sid]) for sid in full if concat_rts[sid]]
        rows.append(
            {
                "policy": policy,
                "maze": "⊕",
                "steps": sum_steps if model_ok else None,
                "steps_observed": mean([float(sum(1 for _ in concat_rts[s])) for s in full]),
                "err_p": sum_err_p if model_ok else None,
                "err_p_counted": sum_err_p_counted if model_ok else None,
                "err_h": mean(totals),
                "err_h_sd": sd(totals),
                "rt_ms": mean(pooled),
                "rt_ms_sd": sd([x for x in per_participant_rt if x is not None]),
                "n": len(full),
            }
        )
    return rows


# ---- heatmaps -------------------------------------------------------------------------------


def heatmap_cells(
    trajectories: Sequence[TrajectoryRow], options: AnalysisOptions
) -> dict[str, Any]:
    """Per-cell values of one maze x policy over the given (included) trajectories.

    visit_rate = #visits / #participants; error_rate = #errors / #visits;
    mean_rt_ms = total RT / #visits; reflex_rate = #(RT < 150 ms) / #visits. Caps are applied
    when drawing, never here.
    """
    participants = len({t.session_id for t in trajectories})
    acc: dict[str, dict[str, float]] = defaultdict(
        lambda: {"visits": 0, "errors": 0, "rt_sum": 0.0, "reflex": 0}
    )
    for t in trajectories:
        for s in t.counted(options):
            c = acc[s.cell]
            c["visits"] += 1
            c["errors"] += 0 if s.correct else 1
            c["rt_sum"] += s.rt_ms
            c["reflex"] += 1 if s.rt_ms < REFLEX_MS else 0
    cells: dict[str, dict[str, Any]] = {}
    for name, c in acc.items():
        v = c["visits"]
        cells[name] = {
            "visits": int(v),
            "errors": int(c["errors"]),
            "visit_rate": v / participants if participants else None,
            "error_rate": c["errors"] / v,
            "mean_rt_ms": c["rt_sum"] / v,
            "reflex_rate": c["reflex"] / v,
        }
    return {"participants": participants, "cells": cells}


# ---- questionnaire and rankings -----------------------------------------------------------


def questionnaire_summary(
    rows: Sequence[QuestionnaireRow], policies: Sequence[str] = TABLE_POLICIES
) -> list[dict[str, Any]]:
    """Mean +- SE per policy and item (SE = sample SD / sqrt(n))."""
    out = []
    for policy in policies:
        sel = [r for r in rows if r.policy == policy]
        for item in ITEMS:
            xs = [float(v) for r in sel if (v := getattr(r, item)) is not None]
            out.append(
                {"policy": policy, "item": item, "mean": mean(xs), "se": se(xs), "n": len(xs)}
            )
    return out


def ranking_tables(rows: Sequence[RankingRow], which: str) -> dict[str, Any]:
    """Complete orderings with vote counts (most votes first) and the 1st/2nd/3rd score table."""
    orders: Counter[str] = Counter()
    scores: dict[str, dict[str, int]] = {
        pos: {lab: 0 for lab in RANK_LABELS.values()} for pos in ("1st", "2nd", "3rd")
    }
    for r in rows:
        ranking = getattr(r, which)
        labels = [RANK_LABELS.get(p, "?") for p in ranking]
        orders["".join(labels)] += 1
        for pos, lab in zip(("1st", "2nd", "3rd"), labels, strict=False):
            if lab in scores[pos]:
                scores[pos][lab] += 1
    ordered = sorted(orders.items(), key=lambda kv: (-kv[1], kv[0]))
    return {
        "orderings": [{"order": o, "votes": n} for o, n in ordered],
        "scores": scores,
        "n": len(rows),
    }


# ---- everything -----------------------------------------------------------------------------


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
) -> dict[str, Any]:
    """Apply both exclusion rules, then Table 1, heatmap cells, questionnaire and rankings."""
    participant_ids = dict(participant_ids or {})
    for t in trajectories:
        participant_ids.setdefault(t.session_id, t.participant_id)
    test = [t for t in trajectories if t.maze in mazes]
    incomplete = [t for t in test if not t.complete]
    complete = [t for t in test if t.complete]
    means = participant_mean_rts(complete, options)
    overall, overall_sd, threshold, outliers = rt_outliers(means, options.outlier_sd)
    excluded = [
        {
            "session_id": sid,
            "participant_id": participant_ids.get(sid, ""),
            "mean_rt_ms": means[sid],
            "threshold_ms": threshold,
            "reason": (
                f"mean RT {means[sid]:.0f} ms > overall mean {overall:.0f} ms"
                f" + {options.outlier_sd:g} SD ({overall_sd:.0f} ms) = {threshold:.0f} ms"
            ),
        }
        for sid in sorted(outliers, key=lambda s: -means[s])
        if overall is not None and overall_sd is not None and threshold is not None
    ]
    included = [t for t in complete if t.session_id not in outliers]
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
    return {
        "options": {
            "exclude_first_step": options.exclude_first_step,
            "outlier_sd": options.outlier_sd,
        },
        "participants": {
            "with_data": len(means),
            "included": len({t.session_id for t in included}),
            "excluded": excluded,
            "overall_mean_rt_ms": overall,
            "overall_sd_rt_ms": overall_sd,
            "threshold_ms": threshold,
            "incomplete_trajectories": len(incomplete),
        },
        "table1": table1(included, model, mazes, goals, starts, options),
        "heatmaps": heatmaps,
        "questionnaire": questionnaire_summary(questionnaires),
        "rankings": {
            "anticipation": ranking_tables(rankings, "rank_anticipation"),
            "logic": ranking_tables(rankings, "rank_logic"),
        },
    }


# ---- data-quality flags (dashboard) ---------------------------------------------------------

REFLEX_RUN = 5  # a run of this many consecutive < 150 ms responses is flagged


def longest_reflex_run(rts: Sequence[float], threshold_ms: float = REFLEX_MS) -> int:
    best = run = 0
    for rt in rts:
        run = run + 1 if rt < threshold_ms else 0
        best = max(best, run)
    return best


def quality_flags(
    rts_by_session: Mapping[str, Sequence[tuple[int, int, int, float]]],
    blur_counts: Mapping[str, int],
    options: AnalysisOptions,
) -> dict[str, dict[str, Any]]:
    """Per session: mean RT (counted test steps), outlier flag (paper's rule), longest run of
    < 150 ms responses, blur count. rts are (block, maze_position, step, rt_ms) in order."""
    means: dict[str, float] = {}
    for sid, rows in rts_by_session.items():
        counted = [rt for _, _, step, rt in rows if not (options.exclude_first_step and step == 0)]
        if counted:
            means[sid] = sum(counted) / len(counted)
    _, _, threshold, outliers = rt_outliers(means, options.outlier_sd)
    out = {}
    for sid in set(rts_by_session) | set(blur_counts):
        run = longest_reflex_run([rt for *_, rt in rts_by_session.get(sid, [])])
        blur = int(blur_counts.get(sid, 0))
        flags = []
        if sid in outliers:
            flags.append("rt_outlier")
        if run >= REFLEX_RUN:
            flags.append("reflex_run")
        if blur > 0:
            flags.append("blur")
        out[sid] = {
            "mean_rt_ms": means.get(sid),
            "rt_threshold_ms": threshold,
            "longest_reflex_run": run,
            "blur_count": blur,
            "flags": flags,
        }
    return out

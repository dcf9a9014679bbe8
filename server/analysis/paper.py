"""The paper's analysis of collected data: Table 1, heatmap cells, questionnaire, rankings.

Pure functions over plain rows (built by server/analysis/dataset.py from a Dataset) and a model
provider (the study runtime), so a constructed dataset can be checked by hand; no database, no
web. Definitions and the decisions they embody are in docs/analysis.md; the section names there
match the function names. server/analysis/pipeline.py puts them together.
"""

from __future__ import annotations

import math
from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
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
    """The first-response rule and the exclusion rules (docs/analysis.md), all configurable."""

    exclude_first_step: bool = True  # "the first response of each maze was removed"
    outlier_sd: float | None = 3.0  # participant mean RT > overall mean + k SD; None = off
    reflex_rule: bool = True  # more than reflex_share of the test responses < reflex_ms
    reflex_ms: float = 150.0
    reflex_share: float = 0.5
    hidden_rule: bool = True  # more than hidden_share answered while hidden or blurred
    hidden_share: float = 0.1
    manual_rule: bool = True  # the researcher's audited exclusions
    questionnaire_rules: tuple[str, ...] = ("manual", "reflex", "hidden")
    include_pilot: bool = False  # pilot sessions (sessions.pilot) are left out unless asked
    mixed_models: bool = True  # the statistics' mixed-effects models (the slow part)
    bootstrap_seed: int = 0

    def as_dict(self) -> dict[str, Any]:
        return {
            "exclude_first_step": self.exclude_first_step,
            "outlier_sd": self.outlier_sd,
            "reflex_rule": self.reflex_rule,
            "reflex_ms": self.reflex_ms,
            "reflex_share": self.reflex_share,
            "hidden_rule": self.hidden_rule,
            "hidden_share": self.hidden_share,
            "manual_rule": self.manual_rule,
            "questionnaire_rules": list(self.questionnaire_rules),
            "include_pilot": self.include_pilot,
            "mixed_models": self.mixed_models,
            "bootstrap_seed": self.bootstrap_seed,
        }


@dataclass
class StepRow:
    step: int
    cell: str
    correct: bool
    rt_ms: float
    received_at: datetime | None = None  # orders the response among the page events
    hidden: bool = False  # answered while the page was hidden or blurred (exclusions.py)
    predicted_action: str = ""
    robot_action: str = ""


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
    block: int = 0
    maze_position: int = 0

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

    visit_rate = #responses given in the cell / #participants, every response counted (the
    background: the paper's start cells are full blue although their first response is not
    analysed); visits = the counted responses (first one excluded when the option says so);
    error_rate = #errors / visits; mean_rt_ms = total RT / visits; reflex_rate = #(RT < 150 ms) /
    visits (None where visits = 0). Caps are applied when drawing, never here.
    """
    participants = len({t.session_id for t in trajectories})
    acc: dict[str, dict[str, float]] = defaultdict(
        lambda: {"visits_all": 0, "visits": 0, "errors": 0, "rt_sum": 0.0, "reflex": 0}
    )
    for t in trajectories:
        for s in sorted(t.steps, key=lambda s: s.step):
            c = acc[s.cell]
            c["visits_all"] += 1
            if options.exclude_first_step and s.step == 0:
                continue
            c["visits"] += 1
            c["errors"] += 0 if s.correct else 1
            c["rt_sum"] += s.rt_ms
            c["reflex"] += 1 if s.rt_ms < REFLEX_MS else 0
    cells: dict[str, dict[str, Any]] = {}
    for name, c in sorted(acc.items()):
        v = c["visits"]
        cells[name] = {
            "visits": int(v),
            "visits_all": int(c["visits_all"]),
            "errors": int(c["errors"]),
            "visit_rate": c["visits_all"] / participants if participants else None,
            "error_rate": c["errors"] / v if v else None,
            "mean_rt_ms": c["rt_sum"] / v if v else None,
            "reflex_rate": c["reflex"] / v if v else None,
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
    # Equal votes: the ordering whose first label is ranked first more often comes first, then
    # by name (the paper's Logic table lists CAB before BCA, both with 3 votes: C is first 11
    # times, B 7).
    ordered = sorted(
        orders.items(), key=lambda kv: (-kv[1], -scores["1st"].get(kv[0][:1], 0), kv[0])
    )
    return {
        "orderings": [{"order": o, "votes": n} for o, n in ordered],
        "scores": scores,
        "n": len(rows),
    }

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

# The study's conditions, labels and questionnaire items come from its config (the runtime); the
# questionnaire columns a stored row has besides `answers` (rows stored before items were the
# study's own have only these):
LEGACY_ITEMS: tuple[str, ...] = ("anticipation", "logic", "surprise")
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
    state: str | None = None  # "C3:full", "C3:N" where the task has more than the cell

    @property
    def tank(self) -> str | None:
        """The firefighter robot's tank when asked ("full" / "empty"), else None."""
        if self.state and self.state.endswith((":full", ":empty")):
            return self.state.rsplit(":", 1)[1]
        return None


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
    """One block's questionnaire: `answers` holds every item of the study; the paper's three
    columns are kept for rows that only have them (stored before items were configurable)."""

    session_id: str
    policy: str
    anticipation: int | None = None  # None: the study does not ask this item
    logic: int | None = None
    surprise: int | None = None
    answers: Mapping[str, int | None] = field(default_factory=dict)

    def value(self, item: str) -> int | None:
        if item in self.answers:
            return self.answers[item]
        return getattr(self, item) if item in LEGACY_ITEMS else None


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


def conditions_of(rows: Sequence[Any]) -> list[str]:
    """The conditions (`policy`) of rows in order of first appearance: the default order when a
    caller gives none (the pipeline always gives the config's)."""
    return list(dict.fromkeys(str(r.policy) for r in rows))


def table1(
    trajectories: Sequence[TrajectoryRow],
    model: ModelProvider | None,
    mazes: Sequence[str],
    goals: Mapping[str, Sequence[str]],
    starts: Mapping[str, str],
    options: AnalysisOptions,
    policies: Sequence[str] | None = None,
    labels: Mapping[str, str] | None = None,
) -> list[dict[str, Any]]:
    """Rows per condition x maze then the concatenated row (maze "⊕"), from included
    trajectories; conditions in the given order (default: as they appear), each row with its
    condition's `label` (default the name).

    err_h: errors per trajectory over counted steps, mean +- SD over participants.
    rt_ms: each trajectory's mean RT over counted steps, mean +- SD over participants.
    A participant with several trajectories of one condition on one maze (a between-subject
    design's repeated blocks) counts once, with the mean of them: n is always participants.
    err_p: the solver's -V(s0) (every step); err_p_counted subtracts the model's expected error at
    the first step (the start state) when the first response is excluded, so it compares with
    err_h.
    """
    by_key: dict[tuple[str, str], dict[str, list[TrajectoryRow]]] = defaultdict(
        lambda: defaultdict(list)
    )
    for t in trajectories:
        by_key[(t.policy, t.maze)][t.session_id].append(t)
    rows: list[dict[str, Any]] = []
    names = list(policies) if policies is not None else conditions_of(trajectories)
    for policy in names:
        label = (labels or {}).get(policy, policy)
        concat_err: dict[str, float] = defaultdict(float)
        concat_rts: dict[str, list[float]] = defaultdict(list)
        concat_steps: dict[str, float] = defaultdict(float)
        concat_mazes: dict[str, int] = defaultdict(int)
        sum_steps = sum_err_p = sum_err_p_counted = 0.0
        model_ok = model is not None
        for maze in mazes:
            errs: list[float] = []
            rts: list[float] = []
            counted_steps: list[float] = []
            for sid, runs in by_key.get((policy, maze), {}).items():
                counted = [t.counted(options) for t in runs]
                err = mean([float(sum(1 for s in c if not s.correct)) for c in counted])
                n_counted = mean([float(len(c)) for c in counted])
                assert err is not None and n_counted is not None  # runs is never empty
                errs.append(err)
                counted_steps.append(n_counted)
                per_run = [sum(s.rt_ms for s in c) / len(c) for c in counted if c]
                if per_run:
                    rts.append(sum(per_run) / len(per_run))
                concat_err[sid] += err
                concat_steps[sid] += n_counted
                concat_rts[sid].extend(s.rt_ms for c in counted for s in c)
                concat_mazes[sid] += 1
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
                    "label": label,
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
        # ⊕: only participants with an included trajectory on every maze of this condition.
        full = [sid for sid, n in concat_mazes.items() if n == len(mazes)]
        totals = [concat_err[sid] for sid in full]
        pooled = [rt for sid in full for rt in concat_rts[sid]]
        per_participant_rt = [mean(concat_rts[sid]) for sid in full if concat_rts[sid]]
        rows.append(
            {
                "policy": policy,
                "label": label,
                "maze": "⊕",
                "steps": sum_steps if model_ok else None,
                "steps_observed": mean([concat_steps[s] for s in full]),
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
    trajectories: Sequence[TrajectoryRow], options: AnalysisOptions, tank: str | None = None
) -> dict[str, Any]:
    """Per-cell values of one maze x policy over the given (included) trajectories.

    visit_rate = #responses given in the cell / #participants, every response counted (the
    background: the paper's start cells are full blue although their first response is not
    analysed); visits = the counted responses (first one excluded when the option says so);
    error_rate = #errors / visits; mean_rt_ms = total RT / visits; reflex_rate = #(RT < 150 ms) /
    visits (None where visits = 0). Caps are applied when drawing, never here.
    tank ("full" / "empty"): only the responses given with the firefighter robot's tank so (one
    heatmap per tank state); the oriented robot's headings share their cell's square.
    """
    participants = len({t.session_id for t in trajectories})
    acc: dict[str, dict[str, float]] = defaultdict(
        lambda: {"visits_all": 0, "visits": 0, "errors": 0, "rt_sum": 0.0, "reflex": 0}
    )
    for t in trajectories:
        for s in sorted(t.steps, key=lambda s: s.step):
            if tank is not None and s.tank != tank:
                continue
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
    rows: Sequence[QuestionnaireRow],
    policies: Sequence[str] | None = None,
    items: Sequence[str] | None = None,
    labels: Mapping[str, str] | None = None,
) -> list[dict[str, Any]]:
    """Mean +- SE per condition and item (SE = sample SD / sqrt(n)), conditions and items in the
    given order (defaults: as they appear in the rows). A participant who rated one condition in
    several blocks (between-subject blocks) counts once, with the mean of their ratings."""
    names = list(policies) if policies is not None else conditions_of(rows)
    if items is None:
        items = list(dict.fromkeys(k for r in rows for k in (r.answers or LEGACY_ITEMS)))
    out = []
    for policy in names:
        sel = [r for r in rows if r.policy == policy]
        for item in items:
            by_session: dict[str, list[float]] = defaultdict(list)
            for r in sel:
                v = r.value(item)
                if v is not None:
                    by_session[r.session_id].append(float(v))
            xs = [sum(v) / len(v) for _, v in sorted(by_session.items())]
            out.append(
                {
                    "policy": policy,
                    "label": (labels or {}).get(policy, policy),
                    "item": item,
                    "mean": mean(xs),
                    "se": se(xs),
                    "n": len(xs),
                }
            )
    return out


def rank_letters(policies: Sequence[str]) -> dict[str, str]:
    """The ranking tables' letters: A, B, C... in the config's condition order (the paper's
    tab|prefBis: A = pi_mdps, B = pi_mdpb, C = pi_pred, its conditions' order)."""
    return {p: _letter(i) for i, p in enumerate(policies)}


def _letter(i: int) -> str:
    return chr(ord("A") + i) if i < 26 else f"A{i}"


def _ordinal(n: int) -> str:
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"


def ranking_tables(
    rows: Sequence[RankingRow], which: str, policies: Sequence[str] | None = None
) -> dict[str, Any]:
    """Complete orderings with vote counts (most votes first) and the score table (how often
    each letter is ranked 1st, 2nd, ...); letters by rank_letters(policies) (default: the
    conditions as they appear in the rankings)."""
    names = (
        list(policies)
        if policies is not None
        else list(dict.fromkeys(p for r in rows for p in getattr(r, which)))
    )
    letters = rank_letters(names)
    positions = [_ordinal(i + 1) for i in range(max(len(names), 1))]
    orders: Counter[str] = Counter()
    scores: dict[str, dict[str, int]] = {
        pos: {lab: 0 for lab in letters.values()} for pos in positions
    }
    for r in rows:
        ranking = getattr(r, which)
        ranked = [letters.get(p, "?") for p in ranking]
        orders["".join(ranked)] += 1
        for pos, lab in zip(positions, ranked, strict=False):
            if lab in scores[pos]:
                scores[pos][lab] += 1
    # Equal votes: the ordering whose first label is ranked first more often comes first, then
    # by name (the paper's Logic table lists CAB before BCA, both with 3 votes: C is first 11
    # times, B 7).
    ordered = sorted(
        orders.items(), key=lambda kv: (-kv[1], -scores[positions[0]].get(kv[0][:1], 0), kv[0])
    )
    return {
        "orderings": [{"order": o, "votes": n} for o, n in ordered],
        "scores": scores,
        "letters": letters,
        "n": len(rows),
    }

"""Which participants the analysis leaves out, and why: the manual rule, the reflex rule, the
hidden-page rule and the paper's RT-outlier rule (docs/analysis.md, "Exclusion rules").

Pure functions over the analysis rows (server/analysis/dataset.py); each rule names the sessions it
removes with a reason, so the page and analysis.json can show what every rule does on its own.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from server.analysis.paper import AnalysisOptions, StepRow, TrajectoryRow, mean, sd

RULES: tuple[str, ...] = ("manual", "reflex", "hidden", "rt_outlier")
# A step whose interval holds one of these events was answered while the page was hidden/blurred.
HIDING_EVENTS = frozenset({"blur", "visibility_hidden"})


@dataclass(frozen=True)
class ManualState:
    """The manual exclusion in force for a session: the latest "exclude" row of its log."""

    session_id: str
    reason: str
    actor: str
    at: str  # ISO 8601 UTC


@dataclass(frozen=True)
class EventRow:
    """A page event as the hidden rule needs it (received_at orders it among the responses)."""

    session_id: str
    kind: str
    block: int | None
    maze_position: int | None
    received_at: datetime


@dataclass
class Exclusions:
    """Every rule's verdict. `entries` is analysis.json's participants.excluded."""

    entries: list[dict[str, Any]] = field(default_factory=list)
    rules: list[dict[str, Any]] = field(default_factory=list)
    excluded: set[str] = field(default_factory=set)  # left out of Table 1 and the heatmaps
    questionnaire_excluded: set[str] = field(default_factory=set)  # and of the questionnaires
    means: dict[str, float] = field(default_factory=dict)
    overall_mean: float | None = None
    overall_sd: float | None = None
    threshold_ms: float | None = None

    def rules_of(self, session_id: str) -> list[str]:
        return [e["rule"] for e in self.entries if e["session_id"] == session_id]


# ---- the paper's RT rule --------------------------------------------------------------------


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


# ---- answered while hidden ------------------------------------------------------------------


def mark_hidden_steps(trajectories: Sequence[TrajectoryRow], events: Iterable[EventRow]) -> None:
    """Set StepRow.hidden on every step answered while the page was hidden or blurred.

    A step counts when a blur or visibility_hidden event of the same session and the same maze
    (block, maze_position) was received after the previous response of that maze and no later
    than this step's response (for the first response: since the maze began). The browser's
    outbox sends events and responses one at a time, in the order they happened, so the order
    the server received them in is the order they happened in, across reloads too; the client
    clocks of two page loads cannot be compared (events carry no time origin).
    """
    hiding: dict[tuple[str, int, int], list[datetime]] = defaultdict(list)
    for e in events:
        if e.kind in HIDING_EVENTS and e.block is not None and e.maze_position is not None:
            hiding[(e.session_id, e.block, e.maze_position)].append(e.received_at)
    for found in hiding.values():
        found.sort()
    for t in trajectories:
        times = hiding.get((t.session_id, t.block, t.maze_position))
        if not times:
            continue
        previous: datetime | None = None
        for s in sorted(t.steps, key=_received):
            if s.received_at is None:
                continue
            s.hidden = any(
                (previous is None or at > previous) and at <= s.received_at for at in times
            )
            previous = s.received_at


def _received(s: StepRow) -> tuple[bool, datetime | None, int]:
    return (s.received_at is None, s.received_at, s.step)


# ---- every rule -----------------------------------------------------------------------------


def _share_rule(
    name: str,
    trajectories: Sequence[TrajectoryRow],
    hit: Any,
    limit: float,
    what: str,
    participant_ids: Mapping[str, str],
    means: Mapping[str, float],
) -> list[dict[str, Any]]:
    """Sessions whose share of test responses satisfying `hit` is more than `limit`."""
    counts: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for t in trajectories:
        c = counts[t.session_id]
        for s in t.steps:
            c[0] += 1 if hit(s) else 0
            c[1] += 1
    out = []
    for sid, (k, n) in counts.items():
        if n and k / n > limit:
            out.append(
                _entry(
                    sid,
                    name,
                    f"{k} of {n} test responses ({k / n:.0%}) {what}; more than {limit:.0%}",
                    participant_ids,
                    means,
                    share=k / n,
                    threshold_share=limit,
                )
            )
    return sorted(out, key=lambda e: (-e["share"], e["session_id"]))


def _entry(
    sid: str,
    rule: str,
    reason: str,
    participant_ids: Mapping[str, str],
    means: Mapping[str, float],
    **extra: Any,
) -> dict[str, Any]:
    entry: dict[str, Any] = {
        "session_id": sid,
        "participant_id": participant_ids.get(sid, ""),
        "rule": rule,
        "reason": reason,
        "mean_rt_ms": means.get(sid),
        "threshold_ms": None,
        "share": None,
        "threshold_share": None,
        "at": None,
        "actor": None,
    }
    entry.update(extra)
    return entry


def evaluate(
    trajectories: Sequence[TrajectoryRow],
    manual: Mapping[str, ManualState],
    options: AnalysisOptions,
    participant_ids: Mapping[str, str],
) -> Exclusions:
    """Apply the four rules to the test trajectories in scope (complete or not).

    manual, reflex and hidden each judge every participant on their own; the RT rule then runs
    over the participants the others kept, so a bot's fast responses do not move its threshold.
    """
    means = participant_mean_rts(trajectories, options)
    by_rule: dict[str, list[dict[str, Any]]] = {r: [] for r in RULES}
    in_scope = {t.session_id for t in trajectories} | set(means)
    if options.manual_rule:
        by_rule["manual"] = [
            _entry(sid, "manual", m.reason, participant_ids, means, at=m.at, actor=m.actor)
            for sid, m in sorted(manual.items())
            if sid in in_scope
        ]
    if options.reflex_rule:
        by_rule["reflex"] = _share_rule(
            "reflex",
            trajectories,
            lambda s: s.rt_ms < options.reflex_ms,
            options.reflex_share,
            f"faster than {options.reflex_ms:g} ms",
            participant_ids,
            means,
        )
    if options.hidden_rule:
        by_rule["hidden"] = _share_rule(
            "hidden",
            trajectories,
            lambda s: s.hidden,
            options.hidden_share,
            "answered while the page was hidden or had lost the focus",
            participant_ids,
            means,
        )
    before_rt = {e["session_id"] for r in ("manual", "reflex", "hidden") for e in by_rule[r]}
    kept = {sid: m for sid, m in means.items() if sid not in before_rt}
    overall, overall_sd, threshold, outliers = rt_outliers(kept, options.outlier_sd)
    if overall is not None and overall_sd is not None and threshold is not None:
        by_rule["rt_outlier"] = [
            _entry(
                sid,
                "rt_outlier",
                f"mean RT {means[sid]:.0f} ms > overall mean {overall:.0f} ms"
                f" + {options.outlier_sd:g} SD ({overall_sd:.0f} ms) = {threshold:.0f} ms",
                participant_ids,
                means,
                threshold_ms=threshold,
            )
            for sid in sorted(outliers, key=lambda s: (-means[s], s))
        ]
    result = Exclusions(
        means=means, overall_mean=overall, overall_sd=overall_sd, threshold_ms=threshold
    )
    for rule in RULES:
        result.entries.extend(by_rule[rule])
        sids = [e["session_id"] for e in by_rule[rule]]
        result.excluded.update(sids)
        if rule in options.questionnaire_rules:
            result.questionnaire_excluded.update(sids)
        result.rules.append(
            {
                "rule": rule,
                "enabled": _enabled(rule, options),
                "parameters": _parameters(rule, options),
                "excluded": sids,
            }
        )
    return result


def _enabled(rule: str, options: AnalysisOptions) -> bool:
    return {
        "manual": options.manual_rule,
        "reflex": options.reflex_rule,
        "hidden": options.hidden_rule,
        "rt_outlier": options.outlier_sd is not None,
    }[rule]


def _parameters(rule: str, options: AnalysisOptions) -> dict[str, Any]:
    if rule == "reflex":
        return {"reflex_ms": options.reflex_ms, "reflex_share": options.reflex_share}
    if rule == "hidden":
        return {"hidden_share": options.hidden_share}
    if rule == "rt_outlier":
        return {"outlier_sd": options.outlier_sd}
    return {}

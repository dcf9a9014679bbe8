"""The Dataset: every row one study's analysis reads, as export rows (dicts keyed by the codebook's
column names), and its conversion to the analysis rows of paper.py and exclusions.py.

The server fills a Dataset from the database (server/admin/store.py `load_dataset`), the offline
command from an export bundle (server/analysis/bundle.py); both hand it to the same pipeline
(server/analysis/pipeline.py), which is why the two analyses agree.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any

from server.analysis.exclusions import EventRow, ManualState
from server.analysis.paper import (
    LEGACY_ITEMS,
    AnalysisOptions,
    QuestionnaireRow,
    RankingRow,
    StepRow,
    TrajectoryRow,
)

Row = dict[str, Any]


@dataclass
class Dataset:
    """One or more studies' rows; `scope` picks the sessions of one study."""

    config_text: str
    sessions: list[Row] = field(default_factory=list)
    trajectories: list[Row] = field(default_factory=list)
    predictions: list[Row] = field(default_factory=list)
    questionnaires: list[Row] = field(default_factory=list)
    finals: list[Row] = field(default_factory=list)
    events: list[Row] = field(default_factory=list)
    exclusions: list[Row] = field(default_factory=list)  # the manual exclude/include log


@dataclass
class AnalysisRows:
    """The rows of the sessions in scope, ready for the exclusion rules and the paper's tables."""

    trajectories: list[TrajectoryRow]
    questionnaires: list[QuestionnaireRow]
    rankings: list[RankingRow]
    finals: list[Row]
    manual: dict[str, ManualState]
    participant_ids: dict[str, str]
    sessions: dict[str, Row]  # session_id -> its sessions row, in scope only
    left_out: dict[str, int]  # why sessions of this study are not in scope: pilot, withdrawn


def timestamp(value: Any) -> datetime | None:
    """A received_at as a datetime: the database gives datetimes, a bundle ISO 8601 text."""
    if value is None or value == "":
        return None
    if isinstance(value, datetime):
        return value
    return datetime.fromisoformat(str(value))


def iso_text(value: Any) -> str | None:
    ts = timestamp(value)
    return None if ts is None else ts.isoformat(timespec="microseconds")


def scope(
    dataset: Dataset, config_id: str, content_hash: str, options: AnalysisOptions
) -> dict[str, Row]:
    """Sessions of this study (config id + content hash) that the analysis may use: never the
    withdrawn ones, pilot sessions only with include_pilot."""
    out: dict[str, Row] = {}
    for s in dataset.sessions:
        if s.get("study") != config_id or s.get("study_hash") != content_hash:
            continue
        if s.get("status") == "withdrawn" or (s.get("pilot") and not options.include_pilot):
            continue
        out[str(s["session_id"])] = s
    return out


def _left_out(dataset: Dataset, config_id: str, content_hash: str) -> dict[str, int]:
    counts = {"pilot": 0, "withdrawn": 0}
    for s in dataset.sessions:
        if s.get("study") == config_id and s.get("study_hash") == content_hash:
            if s.get("status") == "withdrawn":
                counts["withdrawn"] += 1
            elif s.get("pilot"):
                counts["pilot"] += 1
    return counts


def manual_states(log: list[Row], sessions: Mapping[str, Row]) -> dict[str, ManualState]:
    """The manual exclusion in force per session: its log's latest row, when that is "exclude"."""
    latest: dict[str, Row] = {}
    for r in sorted(log, key=lambda r: (timestamp(r.get("at")) or datetime.min, r.get("id", 0))):
        latest[str(r["session_id"])] = r
    return {
        sid: ManualState(
            session_id=sid,
            reason=str(r.get("reason") or ""),
            actor=str(r.get("actor") or ""),
            at=iso_text(r.get("at")) or "",
        )
        for sid, r in sorted(latest.items())
        if r.get("action") == "exclude" and sid in sessions
    }


def analysis_rows(
    dataset: Dataset, config_id: str, content_hash: str, options: AnalysisOptions
) -> tuple[AnalysisRows, list[EventRow]]:
    """The test trajectories with their predictions, questionnaires, rankings, manual exclusions
    and page events of the sessions in scope, in a fixed order (so sums do not depend on the
    order the rows came in)."""
    sessions = scope(dataset, config_id, content_hash, options)
    pids = {sid: str(s.get("participant_id") or "") for sid, s in sessions.items()}
    trajs: dict[tuple[str, int, int], TrajectoryRow] = {}
    for t in dataset.trajectories:
        sid = str(t["session_id"])
        if sid not in sessions or t.get("phase") != "test":
            continue
        key = (sid, int(t["block"]), int(t["maze_position"]))
        trajs[key] = TrajectoryRow(
            session_id=sid,
            participant_id=pids[sid],
            policy=str(t["policy"]),
            maze=str(t["maze"]),
            moves=int(t["moves"]),
            bias_order=t.get("bias_order") or None,
            block=key[1],
            maze_position=key[2],
        )
    for p in dataset.predictions:
        key = (str(p["session_id"]), int(p["block"]), int(p["maze_position"]))
        traj = trajs.get(key)
        if traj is None:
            continue
        traj.steps.append(
            StepRow(
                step=int(p["step"]),
                cell=str(p["cell"]),
                correct=bool(p["correct"]),
                rt_ms=float(p["rt_ms"]),
                received_at=timestamp(p.get("received_at")),
                predicted_action=str(p.get("predicted_action") or ""),
                robot_action=str(p.get("robot_action") or ""),
                state=str(p["state"]) if p.get("state") not in (None, "") else None,
            )
        )
    for traj in trajs.values():
        traj.steps.sort(key=lambda s: s.step)
    questionnaires = [
        QuestionnaireRow(
            session_id=str(q["session_id"]),
            policy=str(q["policy"]),
            anticipation=_likert(q.get("anticipation")),
            logic=_likert(q.get("logic")),
            surprise=_likert(q.get("surprise")),
            answers=_answers(q),
        )
        for q in sorted(dataset.questionnaires, key=lambda q: (str(q["session_id"]), q["block"]))
        if str(q["session_id"]) in sessions
    ]
    finals = sorted(
        (f for f in dataset.finals if str(f["session_id"]) in sessions),
        key=lambda f: str(f["session_id"]),
    )
    rankings = [
        RankingRow(
            session_id=str(f["session_id"]),
            rank_anticipation=_ranking(f.get("rank_anticipation")),
            rank_logic=_ranking(f.get("rank_logic")),
        )
        for f in finals
    ]
    events = [
        EventRow(
            session_id=str(e["session_id"]),
            kind=str(e["kind"]),
            block=None if e.get("block") in (None, "") else int(e["block"]),
            maze_position=None if e.get("maze_position") in (None, "") else int(e["maze_position"]),
            received_at=ts,
        )
        for e in dataset.events
        if str(e["session_id"]) in sessions and (ts := timestamp(e.get("received_at")))
    ]
    rows = AnalysisRows(
        trajectories=[trajs[k] for k in sorted(trajs)],
        questionnaires=questionnaires,
        rankings=rankings,
        finals=finals,
        manual=manual_states(dataset.exclusions, sessions),
        participant_ids=pids,
        sessions=sessions,
        left_out=_left_out(dataset, config_id, content_hash),
    )
    return rows, events


def _likert(value: Any) -> int | None:
    return None if value is None or value == "" else int(value)


def _answers(q: Row) -> dict[str, int | None]:
    """A questionnaire row's items: its `answers` (the export's JSON text; a dict from the
    database), else the paper's three columns (rows from before items were the study's)."""
    raw = q.get("answers")
    if isinstance(raw, str) and raw:
        raw = json.loads(raw)
    if isinstance(raw, dict) and raw:
        return {str(k): _likert(v) for k, v in raw.items()}
    return {k: _likert(q.get(k)) for k in LEGACY_ITEMS if k in q}


def _ranking(value: Any) -> list[str]:
    """A ranking as exported: policies best first, '>'-separated."""
    if not value:
        return []
    return [p for p in str(value).split(">") if p]


def included_rows(trajectories: list[TrajectoryRow], included: set[str]) -> list[Row]:
    """The long-format table of the included test-phase predictions (complete trajectories of
    participants no rule excluded), one row per response, first responses included and flagged:
    what the statistics and observer models read."""
    out: list[Row] = []
    for t in trajectories:
        if t.session_id not in included or not t.complete:
            continue
        previous: str | None = None
        for s in t.steps:
            out.append(
                {
                    "session_id": t.session_id,
                    "participant_id": t.participant_id,
                    "condition": t.policy,
                    "policy": t.policy,
                    "bias_order": t.bias_order,
                    "maze": t.maze,
                    "block": t.block,
                    "maze_position": t.maze_position,
                    "step": s.step,
                    "cell": s.cell,
                    "state": s.state or s.cell,
                    "robot_action": s.robot_action,
                    "previous_robot_action": previous,
                    "predicted_action": s.predicted_action,
                    "correct": s.correct,
                    "rt_ms": s.rt_ms,
                    "first_step": s.step == 0,
                }
            )
            previous = s.robot_action
    return out

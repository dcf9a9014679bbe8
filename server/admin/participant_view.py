"""One participant's session as the participant page shows it and GET
/api/admin/sessions/{session_id}.json answers: identity and status, the assignment, every trial
with its layout, the robot's path, each stored prediction and the page events on a time line,
the questionnaires and final answers, and the exclusion rules that apply.

Time line: each step's robot onset and key press on the page's clock (`performance.now()` ms,
relative to the trial's first onset). A page event carries `client_ts` on the clock of the page
load that sent it, but no time origin; it is placed on the clock of the prediction of its step
when it falls inside that step's turn (after the previous key press, by the same rule as the
hidden-page exclusion), else it keeps its step but has no time (`t_ms: null`), which happens
when the page was reloaded during that step.
"""

from __future__ import annotations

import tomllib
from collections import defaultdict
from collections.abc import Mapping, Sequence
from typing import Any

from sqlalchemy.orm import Session

from server.admin import service, sessions, store
from server.admin.cache import AnalysisCache
from server.clock import as_utc, iso_or_none, utcnow
from server.db.models import PageEvent, Prediction, SessionStatus
from server.study.runtime import StudyRuntime
from solver import SolverConfigError, config_grid

# An event this much before the turn's start or after its key press still belongs to it: the
# key press and a blur can be a few ms apart, in either order, on a busy page.
SLACK_MS = 250.0


def layouts_of(record: store.SessionRecord, runtime: StudyRuntime) -> dict[str, list[str]]:
    """Maze name -> layout rows (top first): the running study's grids, or, for a session of an
    earlier config, the layouts of that config's stored text."""
    if (record.study.config_id, record.study.content_hash) == (
        runtime.config_id,
        runtime.content_hash,
    ):
        return {name: list(g.rows) for name, g in runtime.grids.items()}
    try:
        data = tomllib.loads(record.study.config_text)
    except tomllib.TOMLDecodeError:
        return {}
    out: dict[str, list[str]] = {}
    for name in {t.maze for t in record.trials}:
        practice = data.get("study", {}).get("practice", {})
        if practice.get("maze") == name and practice.get("layout"):
            out[name] = [r for r in str(practice["layout"]).strip("\n").splitlines() if r]
            continue
        try:
            out[name] = list(config_grid(data, name).rows)
        except (SolverConfigError, KeyError, ValueError):
            continue
    return out


def _colors(record: store.SessionRecord, runtime: StudyRuntime) -> dict[str, str]:
    if record.study.content_hash == runtime.content_hash:
        return dict(runtime.config.study.colors)
    try:
        colors = tomllib.loads(record.study.config_text).get("study", {}).get("colors", {})
    except tomllib.TOMLDecodeError:
        return {}
    return {str(k): str(v) for k, v in colors.items()}


def timeline(
    predictions: Sequence[Prediction], events: Sequence[PageEvent]
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(steps, events) of one trial with their times on the page clock (module docstring).

    An event's step (`at_step`) is the one it names (early presses do), else the first step whose
    prediction was received no earlier than the event: events and predictions leave the page in
    one queue, so their receipt order is their order (docs/analysis.md, the hidden rule).
    `at_step` is None for an event after the trial's last stored response."""
    ordered = sorted(predictions, key=lambda p: p.step)
    by_step = {p.step: p for p in ordered}
    origin = ordered[0].time_origin + ordered[0].onset_ts if ordered else None

    def rel(p: Prediction, ts: float) -> float:
        assert origin is not None
        return round(p.time_origin + ts - origin, 3)

    steps = [
        {
            "step": p.step,
            "cell": p.cell,
            "robot_action": p.robot_action,
            "predicted_action": p.predicted_action,
            "correct": bool(p.correct),
            "rt_ms": round(p.rt_ms, 3),
            "early_presses": p.early_presses,
            "onset_ts": round(p.onset_ts, 3),
            "key_ts": round(p.key_ts, 3),
            "time_origin": round(p.time_origin, 3),
            "received_at": iso_or_none(p.received_at),
            "t_onset_ms": rel(p, p.onset_ts),
            "t_key_ms": rel(p, p.key_ts),
        }
        for p in ordered
    ]
    out_events = []
    for e in events:
        at_step = e.step
        received = as_utc(e.received_at)
        if at_step is None and received is not None:
            at_step = next(
                (p.step for p in ordered if (as_utc(p.received_at) or received) >= received), None
            )
        t_ms = None
        own = by_step.get(at_step) if at_step is not None else None
        if e.client_ts is not None and own is not None:
            previous = by_step.get(own.step - 1)
            same_load = previous is not None and previous.time_origin == own.time_origin
            start = previous.key_ts if same_load and previous else own.onset_ts - 60_000.0
            if start - SLACK_MS <= e.client_ts <= own.key_ts + SLACK_MS:
                t_ms = rel(own, e.client_ts)
        elif e.client_ts is not None and at_step is None and ordered:
            last = ordered[-1]
            if e.client_ts >= last.key_ts - SLACK_MS:
                t_ms = rel(last, e.client_ts)
        out_events.append({**_event_row(e), "at_step": at_step, "t_ms": t_ms})
    return steps, out_events


def _event_row(e: PageEvent) -> dict[str, Any]:
    return {
        "kind": e.kind,
        "block": e.block,
        "maze_position": e.maze_position,
        "step": e.step,
        "client_ts": None if e.client_ts is None else round(e.client_ts, 3),
        "detail": e.detail,
        "received_at": iso_or_none(e.received_at),
    }


def session_detail(
    db: Session, runtime: StudyRuntime, session_id: str, cache: AnalysisCache | None = None
) -> dict[str, Any] | None:
    """Everything stored about one session, None if no session has this id."""
    record = store.session_record(db, session_id)
    if record is None:
        return None
    sess, a = record.session, record.assignment
    labels = service.condition_labels(runtime)
    layouts = layouts_of(record, runtime)
    preds: dict[int, list[Prediction]] = defaultdict(list)
    for p in record.predictions:
        preds[p.trajectory_id].append(p)
    trial_events: dict[tuple[int, int], list[PageEvent]] = defaultdict(list)
    outside = []
    trial_keys = {(t.block, t.maze_position) for t in record.trials}
    for e in record.events:
        key = (e.block, e.maze_position)
        if e.block is not None and e.maze_position is not None and key in trial_keys:
            trial_events[(e.block, e.maze_position)].append(e)
        else:
            outside.append(_event_row(e))
    trials = []
    for t in record.trials:
        steps, events = timeline(
            preds.get(t.id, []), trial_events.get((t.block, t.maze_position), [])
        )
        counted = [s for s in steps if s["step"] > 0]
        trials.append(
            {
                "phase": t.phase,
                "block": t.block,
                "maze_position": t.maze_position,
                "maze": t.maze,
                "policy": t.policy,
                "label": labels.get(t.policy, t.policy) if t.phase == "test" else t.policy,
                "bias_order": t.bias_order,
                "robot_color": t.robot_color,
                "layout": layouts.get(t.maze),
                "cells": list(t.cells),
                "actions": list(t.actions),
                "moves": len(t.actions),
                "answered": len(steps),
                "errors": sum(1 for s in steps if not s["correct"]),
                "errors_counted": sum(1 for s in counted if not s["correct"]),
                "mean_rt_ms": (
                    round(sum(s["rt_ms"] for s in steps) / len(steps), 3) if steps else None
                ),
                "steps": steps,
                "events": events,
            }
        )
    status = sess.status
    minutes = runtime.config.study.abandon_after_minutes
    if status == SessionStatus.IN_PROGRESS and service.is_abandoned(
        as_utc(sess.last_seen_at), utcnow(), minutes
    ):
        status = SessionStatus.ABANDONED
    current = (record.study.config_id, record.study.content_hash) == (
        runtime.config_id,
        runtime.content_hash,
    )
    entries = (
        sessions.session_exclusions(db, runtime, cache).get(sess.public_id) if current else None
    )
    latest = record.manual_log[-1] if record.manual_log else None
    colors = dict(zip(a.robot_colors, a.policy_order, strict=False)) if a else {}
    return {
        "session_id": sess.public_id,
        "participant_id": record.participant.external_id,
        "prolific_pid": record.participant.prolific_pid,
        "prolific_study_id": record.participant.prolific_study_id,
        "prolific_session_id": sess.prolific_session_id,
        "study": {
            "config_id": record.study.config_id,
            "content_hash": record.study.content_hash,
            "current": current,
        },
        "status": status,
        "pilot": bool(sess.pilot),
        "started_at": iso_or_none(sess.started_at),
        "last_seen_at": iso_or_none(sess.last_seen_at),
        "consented_at": iso_or_none(sess.consented_at),
        "completed_at": iso_or_none(sess.completed_at),
        "withdrawn_at": iso_or_none(sess.withdrawn_at),
        "completion_code": sess.completion_code,
        "user_agent": sess.user_agent,
        "colors": _colors(record, runtime),
        "assignment": None
        if a is None
        else {
            "order_index": a.order_index,
            "policy_order": list(a.policy_order),
            "policy_labels": [labels.get(p, p) for p in a.policy_order],
            "maze_orders": [list(m) for m in a.maze_orders],
            "robot_colors": list(a.robot_colors),
            "seed": a.seed,
        },
        "exclusion": {
            "analysed": entries is not None,
            "excluded_by": None if entries is None else [e["rule"] for e in entries],
            "entries": entries or [],
            "manual": (
                {"reason": latest.reason, "at": iso_or_none(latest.at), "by": latest.actor}
                if latest is not None and latest.action == "exclude"
                else None
            ),
            "log": [
                {"action": m.action, "reason": m.reason, "by": m.actor, "at": iso_or_none(m.at)}
                for m in record.manual_log
            ],
        },
        "trials": trials,
        "events_outside_trials": outside,
        "questionnaires": [
            {
                "block": q.block,
                "policy": q.policy,
                "label": labels.get(q.policy, q.policy),
                "robot_color": q.robot_color,
                "anticipation": q.anticipation,
                "logic": q.logic,
                "surprise": q.surprise,
                "received_at": iso_or_none(q.received_at),
            }
            for q in record.questionnaires
        ],
        "final": _final(record, colors, labels, runtime),
    }


def _ranking(
    colors: Sequence[str], policy_of: Mapping[str, str], labels: Mapping[str, str]
) -> list[dict[str, Any]]:
    return [
        {
            "color": c,
            "policy": policy_of.get(c),
            "label": labels.get(policy_of.get(c, ""), policy_of.get(c) or "?"),
        }
        for c in colors
    ]


def _final(
    record: store.SessionRecord,
    policy_of: Mapping[str, str],
    labels: Mapping[str, str],
    runtime: StudyRuntime,
) -> dict[str, Any] | None:
    f = record.final
    if f is None:
        return None
    genders = {g.value: g.label for g in runtime.config.study.final.genders}
    return {
        "age": f.age,
        "age_declined": f.age_declined,
        "gender": f.gender,
        "gender_label": genders.get(f.gender, f.gender),
        "gender_self_description": f.gender_self_description,
        "rank_anticipation": _ranking(f.rank_anticipation, policy_of, labels),
        "rank_logic": _ranking(f.rank_logic, policy_of, labels),
        "comments": f.comments,
        "received_at": iso_or_none(f.received_at),
    }

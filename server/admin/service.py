"""The experimenter's services: live status, withdraw/delete, manual exclusions, the analysis of
the current study.

The admin routes (api.py, pages.py) parse a request, call one of these, and answer; these call
the admin store (server/admin/store.py) for every row and the pure analysis (server/analysis/).
"""

from __future__ import annotations

from collections import Counter
from datetime import datetime, timedelta
from typing import Annotated, Any, Literal

from fastapi import HTTPException
from pydantic import BaseModel, ConfigDict, Field, StringConstraints
from sqlalchemy.orm import Session

from server.admin import store
from server.admin.auth import AdminPrincipal
from server.admin.cache import AnalysisCache
from server.analysis import AnalysisOptions, pipeline, quality_flags
from server.analysis.charts import completions_chart
from server.analysis.labels import DEFAULT_LABELS, order_label
from server.analysis.options import (
    AnalysisQuery,
    Include,
    config_analysis,
    options_from_config,
)
from server.clock import as_utc, iso, iso_or_none, utcnow
from server.db.models import SessionStatus
from server.study import catalog
from server.study.runtime import StudyRuntime

__all__ = ["AnalysisQuery", "Include", "config_analysis", "options_from_config"]


def is_abandoned(last_seen: datetime | None, now: datetime, minutes: int) -> bool:
    """In progress but not seen for `minutes`: shown as abandoned, never stored as such."""
    return last_seen is not None and now - last_seen > timedelta(minutes=minutes)


def study_known(db: Session, slug: str) -> bool:
    """Whether a slug names a study: a registry row, or data collected under it."""
    return catalog.get_entry(db, slug) is not None or bool(store.study_rows(db, slug))


def analysis_options(runtime: StudyRuntime, query: AnalysisQuery | None = None) -> AnalysisOptions:
    return options_from_config(runtime.config.analysis, query)


def condition_labels(runtime: StudyRuntime) -> dict[str, str]:
    """Block policy -> its one label: the config's `[conditions.NAME] label` when the study
    declares one, else the paper's (MDP-s / MDP-b / pOAMDP), else the name itself."""
    extra = runtime.config.model_extra or {}
    declared = extra.get("conditions", {})
    out: dict[str, str] = {}
    for name in runtime.policies:
        table = declared.get(name) if isinstance(declared, dict) else None
        label = table.get("label") if isinstance(table, dict) else None
        out[name] = str(label) if label else DEFAULT_LABELS.get(name, name)
    return out


def run_analysis(
    db: Session,
    runtime: StudyRuntime,
    options: AnalysisOptions,
    cache: AnalysisCache | None = None,
) -> dict[str, Any]:
    """The current study's analysis: its Dataset from the database through the one pipeline;
    with `cache`, computed once per (study, options, data fingerprint). The result is shared:
    callers read it, never change it."""

    def compute() -> dict[str, Any]:
        dataset = store.load_dataset(
            db, runtime.config_id, runtime.content_hash, runtime.config_text
        )
        return pipeline.run(dataset, runtime, options)

    if cache is None:
        return compute()
    key = (runtime.study_id, runtime.content_hash, options, store.data_fingerprint(db))
    return cache.get_or_compute(key, compute)


def status_data(
    db: Session, runtime: StudyRuntime, abandon_minutes: int | None, include_pilot: bool = False
) -> dict[str, Any]:
    """The dashboard: sessions with derived status and flags, counts per policy order, studies.
    Pilot sessions are listed (marked) but counted only with include_pilot."""
    now = utcnow()
    minutes = abandon_minutes or runtime.config.study.abandon_after_minutes
    sessions = store.dashboard_sessions(db, runtime.config_id)  # the dashboard is per study
    rts = store.session_rts(db, runtime.config_id)
    manual = store.manual_exclusions_in_force(db)
    counted = {s["session_pk"] for s in sessions if include_pilot or not s["pilot"]}
    pk_to_pub = {s["session_pk"]: s["session_id"] for s in sessions}
    flags = quality_flags(
        {pk_to_pub[pk]: rows for pk, rows in rts.items() if pk in counted},
        {s["session_id"]: s["blur_count"] for s in sessions if s["session_pk"] in counted},
        analysis_options(runtime),
    )
    by_order: dict[str, Counter[str]] = {">".join(o): Counter() for o in runtime.policy_orders}
    out_sessions = []
    for s in sessions:
        status = s["stored_status"]
        if status == SessionStatus.IN_PROGRESS and is_abandoned(s["last_seen_at"], now, minutes):
            status = SessionStatus.ABANDONED
        order_name = ">".join(s["policy_order"]) if s["policy_order"] else "(none)"
        if s["session_pk"] in counted:
            by_order.setdefault(order_name, Counter())[status] += 1
        f = flags.get(s["session_id"], {})
        m = manual.get(s["session_pk"])
        out_sessions.append(
            {
                "session_id": s["session_id"],
                "participant_id": s["participant_id"],
                "prolific_pid": s["prolific_pid"],
                "study": s["study"],
                "status": status,
                "pilot": s["pilot"],
                "policy_order": order_name,
                "current_block": s["current_block"],
                "current_maze": s["current_maze"],
                "current_step": s["current_step"],
                "answered": s["answered"],
                "total": s["total"],
                "started_at": iso_or_none(s["started_at"]),
                "last_seen_at": iso_or_none(s["last_seen_at"]),
                "completed_at": iso_or_none(s["completed_at"]),
                "mean_rt_ms": f.get("mean_rt_ms"),
                "longest_reflex_run": f.get("longest_reflex_run", 0),
                "blur_count": s["blur_count"],
                "flags": f.get("flags", []),
                "manual_exclusion": (
                    {"reason": m.reason, "at": iso(m.at), "by": m.actor} if m else None
                ),
            }
        )
    statuses = tuple(SessionStatus)
    return {
        "now": iso(now),
        "abandon_after_minutes": minutes,
        "include_pilot": include_pilot,
        "totals": {
            k: sum(
                1 for s in out_sessions if s["status"] == k and (include_pilot or not s["pilot"])
            )
            for k in statuses
        },
        "pilot_sessions": sum(1 for s in out_sessions if s["pilot"]),
        "orders": [
            {"order": o, **{k: c.get(k, 0) for k in statuses}, "total": sum(c.values())}
            for o, c in by_order.items()
        ],
        "studies": [
            {
                "config_id": st.config_id,
                "content_hash": st.content_hash,
                "solver_version": st.solver_version,
                "created_at": iso_or_none(st.created_at),
            }
            for st in store.study_rows(db)
        ],
        "sessions": out_sessions,
    }


RECENT_SESSIONS = 10


def dashboard_data(db: Session, runtime: StudyRuntime, include_pilot: bool) -> dict[str, Any]:
    """The dashboard at a glance: status_data, the recruitment target and progress (completed
    sessions of the current study, pilots not counted), completions over time, the most
    recently active sessions."""
    data = status_data(db, runtime, None, include_pilot)
    current = f"{runtime.config_id} ({runtime.content_hash[:8]})"
    completed = [
        datetime.fromisoformat(s["completed_at"])
        for s in data["sessions"]
        if s["status"] == SessionStatus.COMPLETED
        and s["completed_at"]
        and s["study"] == current
        and (include_pilot or not s["pilot"])
    ]
    started = [
        datetime.fromisoformat(s["started_at"])
        for s in data["sessions"]
        if s["started_at"] and s["study"] == current
    ]
    target = runtime.config.study.max_participants
    recent = sorted(data["sessions"], key=lambda s: s["last_seen_at"] or "", reverse=True)[
        :RECENT_SESSIONS
    ]
    now = datetime.fromisoformat(data["now"])
    labels = condition_labels(runtime)
    return {
        **data,
        "orders": [{**o, "label": order_label(o["order"], labels)} for o in data["orders"]],
        "labels": labels,
        "target": target,
        "completed_current": len(completed),
        "progress_percent": (min(100.0, 100.0 * len(completed) / target) if target else None),
        "completions_chart": completions_chart(completed, min(started, default=now), now, target),
        "recent": recent,
    }


def audit_rows(db: Session, limit: int = 20) -> list[dict[str, Any]]:
    """The latest audit records, their times as UTC ISO text."""
    return [
        {
            "at": iso_or_none(as_utc(a.at)),
            "actor": a.actor,
            "action": a.action,
            "target": a.target,
            "detail": a.detail,
        }
        for a in store.recent_audit(db, limit)
    ]


class ExclusionTarget(BaseModel):
    """A manual exclude/include: the session and the researcher's reason (kept, audited)."""

    model_config = ConfigDict(extra="forbid")
    session_id: Annotated[
        str, StringConstraints(strip_whitespace=True, min_length=1, max_length=64)
    ]
    reason: Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=500)]


def set_manual_exclusion(
    db: Session,
    principal: AdminPrincipal,
    action: Literal["exclude", "include"],
    target: ExclusionTarget,
) -> dict[str, Any]:
    """Exclude a session from the analysis (or revoke that), with a reason: one more row of its
    manual_exclusions log and an audit record. 404 when no session has that id."""
    sessions = store.find_sessions(db, session_id=target.session_id)
    if not sessions:
        raise HTTPException(404, f"no session with id {target.session_id!r}")
    sess = sessions[0]
    row = store.add_manual_exclusion(db, sess, action, target.reason, principal.actor)
    store.add_audit(db, principal.actor, action, f"session:{sess.public_id}", target.reason)
    db.commit()
    return {
        "session_id": sess.public_id,
        "excluded": action == "exclude",
        "reason": row.reason,
        "at": iso(row.at),
        "by": row.actor,
    }


class Target(BaseModel):
    """Who to withdraw or delete: exactly one of the three ids."""

    model_config = ConfigDict(extra="forbid")
    session_id: Annotated[str | None, Field(max_length=64)] = None
    participant_id: Annotated[str | None, Field(max_length=200)] = None
    prolific_pid: Annotated[str | None, Field(max_length=200)] = None
    reason: Annotated[str | None, Field(max_length=500)] = None


def apply_action(
    db: Session, principal: AdminPrincipal, action: str, target: Target
) -> dict[str, Any]:
    """Withdraw (status, data kept) or delete (participant and all rows), with an audit record."""
    given = [v for v in (target.session_id, target.participant_id, target.prolific_pid) if v]
    if len(given) != 1:
        raise HTTPException(422, "give exactly one of session_id, participant_id, prolific_pid")
    sessions = store.find_sessions(
        db,
        session_id=target.session_id,
        participant_id=target.participant_id,
        prolific_pid=target.prolific_pid,
    )
    if not sessions:
        raise HTTPException(404, "no matching participant or session")
    label = (
        f"session:{target.session_id}"
        if target.session_id
        else f"participant:{target.participant_id}"
        if target.participant_id
        else f"prolific:{target.prolific_pid}"
    )
    ids = [s.public_id for s in sessions]
    if action == "withdraw":
        n = store.withdraw_sessions(db, sessions, utcnow())
        detail = f"sessions {', '.join(ids)}; {n} newly withdrawn"
        result: dict[str, Any] = {"withdrawn": ids}
    else:
        removed = store.delete_participants_of(db, sessions)
        detail = f"participants {', '.join(removed)}; sessions {', '.join(ids)}"
        result = {"deleted_participants": removed, "deleted_sessions": ids}
    if target.reason:
        detail += f"; reason: {target.reason}"
    store.add_audit(db, principal.actor, action, label[:200], detail)
    db.commit()
    return result

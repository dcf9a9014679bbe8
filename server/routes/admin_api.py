"""/api/admin/...: live status, analysis, exports, withdraw/delete (admin session or bearer
token)."""

from __future__ import annotations

from collections import Counter
from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.orm import Session

from server import admin_store, export
from server.analysis import AnalysisOptions, analyze, quality_flags
from server.auth import AdminDep, AdminPrincipal
from server.deps import ReadSessionDep, RuntimeDep, SessionDep
from server.runtime import StudyRuntime

router = APIRouter(prefix="/api/admin", tags=["admin"])

MEDIA = {"csv": "text/csv; charset=utf-8", "json": "application/json"}


# ---- shared with the pages ---------------------------------------------------------------------


def analysis_options(
    runtime: StudyRuntime | None, exclude_first: bool | None, outlier_sd: float | None
) -> AnalysisOptions:
    """Query parameters over the config's [analysis] table over the paper's rules."""
    extra: dict[str, Any] = {}
    if runtime is not None:
        extra = dict((getattr(runtime.config, "model_extra", None) or {}).get("analysis", {}) or {})
    ef = extra.get("exclude_first_step", True) if exclude_first is None else exclude_first
    k = extra.get("outlier_sd", 3.0) if outlier_sd is None else outlier_sd
    return AnalysisOptions(
        exclude_first_step=bool(ef), outlier_sd=None if k is None or float(k) <= 0 else float(k)
    )


def run_analysis(db: Session, runtime: StudyRuntime, options: AnalysisOptions) -> dict[str, Any]:
    trajectories, questionnaires, rankings, pids = admin_store.load_analysis_rows(
        db, config_id=runtime.config_id, content_hash=runtime.content_hash
    )
    mazes = list(runtime.test_mazes)
    result = analyze(
        trajectories,
        questionnaires,
        rankings,
        model=runtime,
        mazes=mazes,
        goals={m: runtime.grids[m].goals for m in mazes},
        starts={m: runtime.grids[m].start for m in mazes},
        options=options,
        participant_ids=pids,
    )
    result["study"] = {"config_id": runtime.config_id, "content_hash": runtime.content_hash}
    result["layouts"] = {m: list(runtime.grids[m].rows) for m in mazes}
    return result


def status_data(
    db: Session, runtime: StudyRuntime | None, abandon_minutes: int | None
) -> dict[str, Any]:
    """The dashboard: sessions with derived status and flags, counts per policy order, studies."""
    now = datetime.now(UTC)
    minutes = abandon_minutes or (runtime.config.study.abandon_after_minutes if runtime else 60)
    sessions = admin_store.dashboard_sessions(db)
    rts = admin_store.session_rts(db)
    pk_to_pub = {s["session_pk"]: s["session_id"] for s in sessions}
    flags = quality_flags(
        {pk_to_pub[pk]: rows for pk, rows in rts.items() if pk in pk_to_pub},
        {s["session_id"]: s["blur_count"] for s in sessions},
        analysis_options(runtime, None, None),
    )
    by_order: dict[str, Counter[str]] = {}
    if runtime is not None:
        for order in runtime.policy_orders:
            by_order[">".join(order)] = Counter()
    out_sessions = []
    for s in sessions:
        status = s["stored_status"]
        if status == "in_progress" and admin_store.is_abandoned(s["last_seen_at"], now, minutes):
            status = "abandoned"
        order_name = ">".join(s["policy_order"]) if s["policy_order"] else "(none)"
        by_order.setdefault(order_name, Counter())[status] += 1
        f = flags.get(s["session_id"], {})
        out_sessions.append(
            {
                "session_id": s["session_id"],
                "participant_id": s["participant_id"],
                "prolific_pid": s["prolific_pid"],
                "study": s["study"],
                "status": status,
                "policy_order": order_name,
                "current_block": s["current_block"],
                "current_maze": s["current_maze"],
                "current_step": s["current_step"],
                "answered": s["answered"],
                "total": s["total"],
                "started_at": _iso(s["started_at"]),
                "last_seen_at": _iso(s["last_seen_at"]),
                "mean_rt_ms": f.get("mean_rt_ms"),
                "longest_reflex_run": f.get("longest_reflex_run", 0),
                "blur_count": s["blur_count"],
                "flags": f.get("flags", []),
            }
        )
    statuses = ("in_progress", "completed", "abandoned", "withdrawn")
    return {
        "now": now.isoformat(),
        "abandon_after_minutes": minutes,
        "totals": {k: sum(1 for s in out_sessions if s["status"] == k) for k in statuses},
        "orders": [
            {"order": o, **{k: c.get(k, 0) for k in statuses}, "total": sum(c.values())}
            for o, c in by_order.items()
        ],
        "studies": [
            {
                "config_id": st.config_id,
                "content_hash": st.content_hash,
                "solver_version": st.solver_version,
                "created_at": _iso(admin_store.as_utc(st.created_at)),
            }
            for st in admin_store.study_rows(db)
        ],
        "sessions": out_sessions,
    }


def _iso(dt: datetime | None) -> str | None:
    return dt.isoformat() if dt else None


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
    sessions = admin_store.find_sessions(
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
        n = admin_store.withdraw_sessions(db, sessions, datetime.now(UTC))
        detail = f"sessions {', '.join(ids)}; {n} newly withdrawn"
        result: dict[str, Any] = {"withdrawn": ids}
    else:
        removed = admin_store.delete_participants_of(db, sessions)
        detail = f"participants {', '.join(removed)}; sessions {', '.join(ids)}"
        result = {"deleted_participants": removed, "deleted_sessions": ids}
    if target.reason:
        detail += f"; reason: {target.reason}"
    admin_store.add_audit(db, principal.actor, action, label[:200], detail)
    db.commit()
    return result


# ---- routes ----------------------------------------------------------------------------------


@router.get("/status.json")
def status(
    request: Request,
    db: ReadSessionDep,
    principal: AdminDep,
    abandon_after_minutes: Annotated[int | None, Query(ge=1, le=100_000)] = None,
) -> dict[str, Any]:
    """Live dashboard data: sessions, derived status, progress, flags, counts per policy order."""
    runtime = getattr(request.app.state, "runtime", None)
    return status_data(db, runtime, abandon_after_minutes)


@router.get("/analysis.json")
def analysis_json(
    db: ReadSessionDep,
    runtime: RuntimeDep,
    principal: AdminDep,
    exclude_first: bool | None = None,
    outlier_sd: Annotated[float | None, Query(ge=0, le=100)] = None,
) -> dict[str, Any]:
    """The paper's analysis of the current study: Table 1, heatmap cells, questionnaire,
    rankings."""
    return run_analysis(db, runtime, analysis_options(runtime, exclude_first, outlier_sd))


@router.post("/participants/withdraw")
def withdraw(target: Target, db: SessionDep, principal: AdminDep) -> dict[str, Any]:
    """Mark a participant's sessions withdrawn (by session, participant or Prolific id); audited."""
    return apply_action(db, principal, "withdraw", target)


@router.post("/participants/delete")
def delete(target: Target, db: SessionDep, principal: AdminDep) -> dict[str, Any]:
    """Delete a participant and every row they produced; the audit record stays."""
    return apply_action(db, principal, "delete", target)


def _export_route(table: str, fmt: Literal["csv", "json"]) -> None:
    def handler(request: Request, principal: AdminDep) -> StreamingResponse:
        factory = request.app.state.read_sessionmaker
        return StreamingResponse(
            export.stream_table(factory, table, fmt),
            media_type=MEDIA[fmt],
            headers={"Content-Disposition": f'attachment; filename="{table}.{fmt}"'},
        )

    handler.__name__ = f"export_{table}_{fmt}"
    handler.__doc__ = f"Streamed export of {table} as {fmt.upper()} (one row per database row)."
    router.add_api_route(f"/export/{table}.{fmt}", handler, methods=["GET"], name=handler.__name__)


for _table in export.TABLES:
    for _fmt in ("csv", "json"):
        _export_route(_table, _fmt)  # type: ignore[arg-type]


@router.get("/export/bundle.zip")
def export_bundle(request: Request, principal: AdminDep) -> StreamingResponse:
    """Every export, the codebook, the study configs, the solver version and SHA-256 per file."""
    runtime = getattr(request.app.state, "runtime", None)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return StreamingResponse(
        export.stream_bundle(
            request.app.state.read_sessionmaker,
            runtime.config_text if runtime else None,
            runtime.config_id if runtime else None,
        ),
        media_type="application/zip",
        headers={"Content-Disposition": f'attachment; filename="predictability-{stamp}.zip"'},
    )

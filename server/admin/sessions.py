"""The sessions list: every session with its status, progress, quality flags and the analysis's
exclusion rules, filtered, sorted and paged (the sessions page, GET /api/admin/sessions.json).

The exclusion rules are the analysis's own (server/analysis/pipeline.py `exclusion_entries`)
with the config's [analysis] defaults, pilot sessions out of their population as in the
analysis; a session they do not judge (a pilot, a withdrawn session, another study's) has
`excluded_by: null`.
"""

from __future__ import annotations

import math
from datetime import UTC, date, datetime, time, timedelta
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, model_validator
from sqlalchemy.orm import Session

from server.admin import service, store
from server.admin.cache import AnalysisCache
from server.analysis import pipeline
from server.analysis.exclusions import RULES
from server.analysis.labels import order_label
from server.study.runtime import StudyRuntime

SortKey = Literal[
    "started_at",
    "last_seen_at",
    "participant_id",
    "session_id",
    "status",
    "policy_order",
    "progress",
    "mean_rt_ms",
    "blur_count",
]
FLAGS = ("rt_outlier", "reflex_run", "blur")
Status = Literal["in_progress", "completed", "abandoned", "withdrawn"]


class SessionQuery(BaseModel):
    """The sessions list's filters, sort and page; every field optional, an empty value means
    "any" (what an untouched select of the page's GET form sends)."""

    model_config = ConfigDict(extra="forbid")
    status: Status | None = None
    pilot: Literal["exclude", "include", "only"] = "exclude"
    excluded: Literal["included", "excluded", "manual", "reflex", "hidden", "rt_outlier"] | None = (
        None
    )
    started_from: date | None = None  # UTC date, inclusive
    started_to: date | None = None  # UTC date, inclusive
    order: Annotated[str | None, StringConstraints(max_length=300)] = None  # "mdp_s>mdp_b>…"
    flag: Literal["any", "none", "rt_outlier", "reflex_run", "blur"] | None = None
    q: Annotated[str | None, StringConstraints(strip_whitespace=True, max_length=200)] = None
    sort: SortKey = "started_at"
    dir: Literal["asc", "desc"] = "desc"
    page: Annotated[int, Field(ge=1, le=1_000_000)] = 1
    per_page: Annotated[int, Field(ge=1, le=500)] = 50

    @model_validator(mode="before")
    @classmethod
    def _empty_is_any(cls, data: Any) -> Any:
        if isinstance(data, dict):
            return {k: v for k, v in data.items() if v not in ("", None)}
        return data

    @model_validator(mode="after")
    def _dates_in_order(self) -> SessionQuery:
        if self.started_from and self.started_to and self.started_from > self.started_to:
            raise ValueError("started_from: after started_to")
        return self

    def query_params(self, **override: Any) -> dict[str, str]:
        """The non-default fields as URL query parameters (the page's links keep the state)."""
        values = {**self.model_dump(), **override}
        defaults = SessionQuery().model_dump()
        return {k: str(v) for k, v in values.items() if v is not None and v != defaults.get(k)}


def session_exclusions(
    db: Session, runtime: StudyRuntime, cache: AnalysisCache | None = None
) -> dict[str, list[dict[str, Any]]]:
    """session_id -> the exclusion entries (rule, reason) the analysis's default rules give, for
    every session the analysis judges (the current study, no pilot, not withdrawn); with
    `cache`, evaluated once per data fingerprint (the list refreshes every few seconds)."""
    options = service.analysis_options(runtime)

    def compute() -> dict[str, Any]:
        dataset = store.exclusion_dataset(
            db, runtime.config_id, runtime.content_hash, runtime.config_text
        )
        return pipeline.exclusion_entries(
            dataset, runtime.config_id, runtime.content_hash, options, runtime.test_mazes
        )

    if cache is None:
        return compute()
    key = (
        "exclusions",
        runtime.study_id,
        runtime.content_hash,
        options,
        store.data_fingerprint(db),
    )
    return cache.get_or_compute(key, compute)


def _day_start(d: date) -> datetime:
    return datetime.combine(d, time.min, tzinfo=UTC)


def _matches(s: dict[str, Any], q: SessionQuery) -> bool:
    if q.pilot == "exclude" and s["pilot"] or q.pilot == "only" and not s["pilot"]:
        return False
    if q.status and s["status"] != q.status:
        return False
    if q.order and s["policy_order"] != q.order:
        return False
    started = datetime.fromisoformat(s["started_at"]) if s["started_at"] else None
    if q.started_from and (started is None or started < _day_start(q.started_from)):
        return False
    end = q.started_to
    if end and (started is None or started >= _day_start(end) + timedelta(days=1)):
        return False
    rules = s["excluded_by"]
    if q.excluded == "included" and rules != []:
        return False
    if q.excluded == "excluded" and not rules:
        return False
    if q.excluded in RULES and q.excluded not in (rules or []):
        return False
    flags = s["flags"]
    if q.flag == "any" and not flags or q.flag == "none" and flags:
        return False
    if q.flag in FLAGS and q.flag not in flags:
        return False
    if q.q:
        needle = q.q.lower()
        ids = (s["session_id"], s["participant_id"], s["prolific_pid"] or "")
        if not any(needle in str(v).lower() for v in ids):
            return False
    return True


def _sort_value(s: dict[str, Any], key: str) -> Any:
    if key == "progress":
        return s["answered"] / s["total"] if s["total"] else 0.0
    return s[key]


def list_sessions(
    db: Session, runtime: StudyRuntime, q: SessionQuery, cache: AnalysisCache | None = None
) -> dict[str, Any]:
    """`GET /api/admin/sessions.json`: the matching sessions, sorted and paged, with counts."""
    data = service.status_data(db, runtime, None, include_pilot=q.pilot != "exclude")
    exclusions = session_exclusions(db, runtime, cache)
    labels = service.condition_labels(runtime)
    rows = []
    for s in data["sessions"]:
        entries = exclusions.get(s["session_id"])
        rows.append(
            {
                **s,
                "order_label": order_label(s["policy_order"], labels),
                "excluded_by": None if entries is None else [e["rule"] for e in entries],
                "exclusion_reasons": [e["reason"] for e in entries or []],
            }
        )
    matching = [s for s in rows if _matches(s, q)]
    present = [s for s in matching if _sort_value(s, q.sort) is not None]
    missing = [s for s in matching if _sort_value(s, q.sort) is None]
    # Ties keep the session's creation order; rows without a value go last in both directions.
    present.sort(key=lambda s: _sort_value(s, q.sort), reverse=q.dir == "desc")
    ordered = present + missing
    pages = max(1, math.ceil(len(ordered) / q.per_page))
    page = min(q.page, pages)
    start = (page - 1) * q.per_page
    return {
        "now": data["now"],
        "total": len(rows),
        "matching": len(ordered),
        "page": page,
        "per_page": q.per_page,
        "pages": pages,
        "query": q.model_dump(mode="json"),
        "orders": [o["order"] for o in data["orders"]],
        "sessions": ordered[start : start + q.per_page],
    }

"""The solve_jobs table's statements (server/study/jobs.py runs the jobs): every write that can race
another process is a compare-and-set on the job's status, so a job declared dead stays dead."""

from __future__ import annotations

import gzip
import time
from collections.abc import Collection
from datetime import timedelta

from sqlalchemy import delete, select, update
from sqlalchemy.orm import Session

from server.clock import utcnow
from server.db.models import SolveJob, SolveJobStatus

ACTIVE = (SolveJobStatus.QUEUED.value, SolveJobStatus.RUNNING.value)
FINISHED = (SolveJobStatus.DONE.value, SolveJobStatus.FAILED.value)
STOPPED = "the server stopped during the solve: start it again"


def live_key(slug: str, content_hash: str, solver_version: str) -> str:
    return f"{slug}:{content_hash}:{solver_version}"


def get(db: Session, job_id: str) -> SolveJob | None:
    """The job as stored now (not as this session last saw it)."""
    return db.get(SolveJob, job_id, populate_existing=True)


def live_job(db: Session, key: str) -> SolveJob | None:
    """The queued, running or done job of this text and solver version, if any."""
    return db.scalars(select(SolveJob).where(SolveJob.live_key == key)).first()


def result(db: Session, job_id: str) -> bytes | None:
    """A done job's preview.json body, gzip-compressed (None: no such job, or no result)."""
    row = db.execute(
        select(SolveJob.result_gz, SolveJob.result).where(SolveJob.id == job_id)
    ).first()
    if row is None:
        return None
    packed, text = row
    if packed is None and text is not None:  # a job stored by a release before result_gz
        return pack(text)
    return packed


def pack(body: str) -> bytes:
    """gzip at level 1 (about 25 ms for 4.6 MB; level 6 is 3 times slower for a quarter less),
    mtime 0 so that the same body packs to the same bytes."""
    return gzip.compress(body.encode("utf-8"), compresslevel=1, mtime=0)


def add(db: Session, job: SolveJob) -> None:
    """Inserts and commits; IntegrityError when another process made the live job first."""
    db.add(job)
    db.commit()


def fail_if_stale(db: Session, job_id: str, cutoff: float) -> bool:
    """Marks a queued or running job whose heartbeat is older than cutoff (epoch s) failed: its
    process died. False when it is not (any more) such a job. Commits."""
    done = db.execute(
        update(SolveJob)
        .where(SolveJob.id == job_id, SolveJob.status.in_(ACTIVE), SolveJob.heartbeat < cutoff)
        .values(
            status=SolveJobStatus.FAILED.value, live_key=None, error=STOPPED, updated_at=utcnow()
        )
    )
    db.commit()
    return bool(done.rowcount)  # type: ignore[attr-defined]


def set_running(db: Session, job_id: str) -> bool:
    """queued -> running; False when the job is no longer queued (declared dead). Commits."""
    done = db.execute(
        update(SolveJob)
        .where(SolveJob.id == job_id, SolveJob.status == SolveJobStatus.QUEUED.value)
        .values(status=SolveJobStatus.RUNNING.value, updated_at=utcnow(), heartbeat=time.time())
    )
    db.commit()
    return bool(done.rowcount)  # type: ignore[attr-defined]


def set_progress(db: Session, job_id: str, progress: float, message: str) -> bool:
    """A running job's progress; False when it is not running any more. Commits."""
    done = db.execute(
        update(SolveJob)
        .where(SolveJob.id == job_id, SolveJob.status == SolveJobStatus.RUNNING.value)
        .values(progress=progress, message=message, updated_at=utcnow(), heartbeat=time.time())
    )
    db.commit()
    return bool(done.rowcount)  # type: ignore[attr-defined]


def finish(db: Session, job_id: str, packed: bytes, message: str) -> bool:
    """running -> done with its result (pack()'s bytes). Commits."""
    done = db.execute(
        update(SolveJob)
        .where(SolveJob.id == job_id, SolveJob.status == SolveJobStatus.RUNNING.value)
        .values(
            status=SolveJobStatus.DONE.value,
            progress=1.0,
            message=message,
            result_gz=packed,
            updated_at=utcnow(),
        )
    )
    db.commit()
    return bool(done.rowcount)  # type: ignore[attr-defined]


def fail(db: Session, job_id: str, error: str) -> bool:
    """queued or running -> failed with its error; frees the text for a fresh job. Commits."""
    done = db.execute(
        update(SolveJob)
        .where(SolveJob.id == job_id, SolveJob.status.in_(ACTIVE))
        .values(status=SolveJobStatus.FAILED.value, live_key=None, error=error, updated_at=utcnow())
    )
    db.commit()
    return bool(done.rowcount)  # type: ignore[attr-defined]


def beat(db: Session, job_ids: Collection[str]) -> None:
    """The heartbeat of a process's queued and running jobs. Commits."""
    db.execute(
        update(SolveJob)
        .where(SolveJob.id.in_(list(job_ids)), SolveJob.status.in_(ACTIVE))
        .values(heartbeat=time.time())
    )
    db.commit()


def prune(db: Session, keep: int, keep_for: timedelta) -> int:
    """Deletes finished jobs older than keep_for, and all but the newest `keep` finished ones.
    Returns how many went; does not commit."""
    cutoff = utcnow() - keep_for
    newest = (
        select(SolveJob.id)
        .where(SolveJob.status.in_(FINISHED))
        .order_by(SolveJob.updated_at.desc())
        .limit(keep)
    )
    kept = set(db.scalars(newest).all())
    old = db.scalars(
        select(SolveJob.id).where(SolveJob.status.in_(FINISHED), SolveJob.updated_at < cutoff)
    ).all()
    extra = db.scalars(select(SolveJob.id).where(SolveJob.status.in_(FINISHED))).all()
    gone = set(old) | {i for i in extra if i not in kept}
    if gone:
        db.execute(delete(SolveJob).where(SolveJob.id.in_(gone)))
    return len(gone)

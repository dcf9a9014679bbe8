"""Solve jobs: a study's stored text solved off the request path (the preview of
server/study/preview.py), its status, progress and result kept in the database (job_store.py) so
that every worker sees them; the process that accepted the job runs it in a background thread.
docs/studies.md, "Solve jobs"."""

from __future__ import annotations

import json
import logging
import os
import queue
import socket
import threading
import time
import uuid
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

from sqlalchemy.exc import IntegrityError, SQLAlchemyError
from sqlalchemy.orm import Session
from sqlalchemy.orm import sessionmaker as SessionMaker

from server.clock import iso
from server.db.models import SolveJob, SolveJobStatus
from server.errors import Conflict, NotFound, StoreError, TooManyRequests
from server.study import catalog
from server.study import job_store as store
from server.study.config import ConfigError, LoadedConfig, load_config_text
from server.study.preview import preview
from server.study.registry import solver_version
from server.study.runtime import planned_pairs

log = logging.getLogger(__name__)

HEARTBEAT_S = 5.0  # a process renews its jobs' heartbeat this often...
STALE_AFTER_S = 30.0  # ...and a job whose heartbeat is older than this is dead
PROGRESS_EVERY_S = 0.25  # at most 4 progress writes a second per job
QUEUED_PER_WORKER = 4  # jobs a process holds beyond the running ones before it answers 429
KEEP_FINISHED = 20  # finished jobs kept (a result of a 200 x 200 maze is about 5 MB)...
KEEP_FOR = timedelta(hours=24)  # ...and for at most this long
RUNNING_SHARE = 0.95  # the preview's progress is scaled to this; storing the result ends it


class SolveTooLarge(StoreError):
    """422: a study whose mazes x conditions exceed APP_SOLVE_MAX_CELLS."""

    status_code = 422


class _Stopped(Exception):
    """The server is shutting down: the running solve ends at its next stage."""


def job_body(job: SolveJob) -> dict[str, Any]:
    """GET /api/admin/jobs/{job}'s body (docs/api.md, "Solve jobs")."""
    done = job.status == SolveJobStatus.DONE
    return {
        "job": job.id,
        "slug": job.slug,
        "content_hash": job.content_hash,
        "status": job.status,
        "progress": float(job.progress),
        "message": job.message,
        "error": job.error,
        "created_at": iso(job.created_at),
        "updated_at": iso(job.updated_at),
        "result": f"/api/admin/jobs/{job.id}/result.json" if done else None,
    }


def _dump(value: Any) -> str:
    return json.dumps(value, ensure_ascii=False, allow_nan=False, separators=(",", ":"))


def preview_json(body: dict[str, Any]) -> str:
    """The preview as the route sends it (Starlette's JSONResponse: compact, UTF-8, no NaN),
    encoded one condition at a time: json's C encoder holds the GIL for a whole call, about
    0.2 s for a 200 x 200 maze's 4.6 MB at once, a stall of every request meanwhile."""
    mazes = []
    for maze, entry in body["mazes"].items():
        assert list(entry) == ["layout", "conditions"], list(entry)
        conditions = ",".join(f"{_dump(k)}:{_dump(v)}" for k, v in entry["conditions"].items())
        mazes.append(f'{_dump(maze)}:{{"layout":{_dump(entry["layout"])},'
                     f'"conditions":{{{conditions}}}}}')  # fmt: skip
    return '{"mazes":{' + ",".join(mazes) + "}}"


def solve_size(loaded: LoadedConfig) -> tuple[int, str]:
    """(cells x conditions summed over the mazes a preview solves, the largest terms as text)."""
    per_maze: dict[str, int] = {}
    for maze, _key in planned_pairs(loaded):
        per_maze[maze] = per_maze.get(maze, 0) + 1
    terms = []
    for maze, n in per_maze.items():
        rows = loaded.grids[maze].rows
        cells = len(rows) * max((len(r) for r in rows), default=0)
        terms.append((cells * n, f"{maze}: {len(rows)} x {cells // max(len(rows), 1)} cells x {n}"))
    terms.sort(reverse=True)
    return sum(t for t, _ in terms), ", ".join(text for _, text in terms[:3])


def check_size(loaded: LoadedConfig, max_cells: int) -> None:
    total, biggest = solve_size(loaded)
    if total > max_cells:
        raise SolveTooLarge(
            f"this study asks the solver for {total:,} cells x conditions ({biggest}); a solve "
            f"takes at most {max_cells:,} (APP_SOLVE_MAX_CELLS): use smaller mazes or fewer "
            "conditions"
        )


@dataclass(frozen=True)
class _Task:
    job_id: str
    loaded: LoadedConfig


class SolveRunner:
    """One process's solve threads (at most `workers` solves at once, a bounded queue before
    them) and the heartbeat of the jobs it holds. Threads start with the first job."""

    def __init__(self, sessionmaker: SessionMaker[Session], *, workers: int = 1) -> None:
        self.sessionmaker = sessionmaker
        self.workers = workers
        self.capacity = workers * (1 + QUEUED_PER_WORKER)
        self.owner = f"{socket.gethostname()[:60]}:{os.getpid()}:{uuid.uuid4().hex[:8]}"
        self._queue: queue.Queue[_Task | None] = queue.Queue()
        self._held: set[str] = set()  # job ids queued or running here
        self._reserved = 0
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._threads: list[threading.Thread] = []

    # -- admission -------------------------------------------------------------------------

    def reserve(self) -> None:
        """A place for one more job, or TooManyRequests (the caller releases or submits)."""
        with self._lock:
            if self._stopping.is_set():
                raise Conflict("the server is shutting down: start the solve again shortly")
            if len(self._held) + self._reserved >= self.capacity:
                raise TooManyRequests(retry_after=5)
            self._reserved += 1

    def release(self) -> None:
        with self._lock:
            self._reserved -= 1

    def submit(self, job_id: str, loaded: LoadedConfig) -> None:
        """Queues a job whose row exists (status queued), using a reserved place."""
        with self._lock:
            self._reserved -= 1
            self._held.add(job_id)
            self._start_threads()
        self._queue.put(_Task(job_id, loaded))

    def _start_threads(self) -> None:
        if self._threads:
            return
        for i in range(self.workers):
            t = threading.Thread(target=self._work, name=f"solve-{i}", daemon=True)
            t.start()
            self._threads.append(t)
        beat = threading.Thread(target=self._beat, name="solve-heartbeat", daemon=True)
        beat.start()
        self._threads.append(beat)

    def stop(self, timeout: float = 10.0) -> None:
        """Ends the threads: a running solve stops at its next stage; every job still held here
        is failed with store.STOPPED (a new POST starts it again)."""
        self._stopping.set()
        for _ in range(self.workers):
            self._queue.put(None)
        deadline = time.monotonic() + timeout
        for t in self._threads:
            t.join(max(0.0, deadline - time.monotonic()))
        with self._lock:
            held = list(self._held)
        for job_id in held:
            self._write(store.fail, job_id, store.STOPPED)

    # -- the threads --------------------------------------------------------------------------

    def _write(self, fn: Any, *args: Any) -> bool | None:
        """One store write in its own session: its answer, or None for a database fault (logged,
        never raised: a progress write that failed once is no reason to stop the solve)."""
        try:
            with self.sessionmaker() as db:
                return bool(fn(db, *args))
        except SQLAlchemyError as exc:
            log.error("solve job %s: %s failed: %s", args[0] if args else "", fn.__name__, exc)
            return None

    def _beat(self) -> None:
        while not self._stopping.wait(HEARTBEAT_S):
            with self._lock:
                held = list(self._held)
            if held:
                self._write(store.beat, held)

    def _work(self) -> None:
        while True:
            task = self._queue.get()
            if task is None:
                return
            try:
                self._run(task)
            finally:
                with self._lock:
                    self._held.discard(task.job_id)

    def _run(self, task: _Task) -> None:
        if self._stopping.is_set():
            self._write(store.fail, task.job_id, store.STOPPED)
            return
        if not self._write(store.set_running, task.job_id):
            return  # declared dead meanwhile (or the database refused): nothing to do
        last = 0.0
        alive = True

        def progress(fraction: float, message: str) -> None:
            nonlocal last, alive
            if self._stopping.is_set() or not alive:
                raise _Stopped
            now = time.monotonic()
            if now - last >= PROGRESS_EVERY_S:
                last = now
                written = self._write(store.set_progress, task.job_id,
                                      fraction * RUNNING_SHARE, message)  # fmt: skip
                alive = written is not False  # False: no longer running (declared dead)

        t0 = time.perf_counter()
        try:
            body = store.pack(preview_json(preview(task.loaded, progress)))
        except _Stopped:
            self._write(store.fail, task.job_id, store.STOPPED)
            return
        except ConfigError as exc:  # a condition ill-defined on a maze: the loader's words
            self._write(store.fail, task.job_id, str(exc))
            return
        except Exception as exc:  # the solver raising: reported, never lost in a thread
            log.exception("solve job %s failed", task.job_id)
            self._write(store.fail, task.job_id, f"the solver failed: {type(exc).__name__}: {exc}")
            return
        self._write(store.set_progress, task.job_id, RUNNING_SHARE, "storing the result")
        pairs = len(planned_pairs(task.loaded))
        seconds = time.perf_counter() - t0
        message = f"done: {pairs} (maze, condition) pairs solved in {seconds:.1f} s"
        if not self._write(store.finish, task.job_id, body, message):
            self._write(store.fail, task.job_id, "the result could not be stored: start again")


# -- what the routes call ----------------------------------------------------------------------


def _fresh(sessionmaker: SessionMaker[Session], job: SolveJob) -> SolveJob:
    """The job as it stands, a dead process's job (stale heartbeat) turned failed."""
    if job.status in store.ACTIVE and job.heartbeat < time.time() - STALE_AFTER_S:
        with sessionmaker() as db:
            store.fail_if_stale(db, job.id, time.time() - STALE_AFTER_S)
            fresh = store.get(db, job.id)
            assert fresh is not None  # finished jobs are pruned, active ones never
            db.expunge(fresh)
            return fresh
    return job


def start_solve(
    sessionmaker: SessionMaker[Session], runner: SolveRunner, slug: str, max_cells: int
) -> tuple[bool, dict[str, Any]]:
    """(created, body): a new queued job of the study's stored text, or the live (queued,
    running or done) job of the same text. NotFound, SolveTooLarge, ConfigError, 429."""
    with sessionmaker() as db:
        entry = catalog.get_entry(db, slug[:100])
        if entry is None:
            raise NotFound(f"no study with id {slug[:100]!r}")
        text, slug, content_hash = entry.config_text, entry.slug, entry.content_hash
    loaded = load_config_text(text, f"{slug}.toml")
    check_size(loaded, max_cells)
    key = store.live_key(slug, content_hash, solver_version())
    for _attempt in range(3):
        with sessionmaker() as db:
            live = store.live_job(db, key)
            if live is not None:
                db.expunge(live)
        if live is not None:  # (the session is closed first: SQLite has one write lock)
            live = _fresh(sessionmaker, live)
            if live.status != SolveJobStatus.FAILED:
                return False, job_body(live)
        runner.reserve()
        with sessionmaker() as db:
            job = SolveJob(
                id=uuid.uuid4().hex,
                slug=slug,
                content_hash=content_hash,
                solver_version=solver_version(),
                live_key=key,
                status=SolveJobStatus.QUEUED.value,
                progress=0.0,
                message="queued",
                owner=runner.owner,
                heartbeat=time.time(),
            )
            try:
                store.prune(db, KEEP_FINISHED, KEEP_FOR)
                store.add(db, job)
            except IntegrityError:  # another worker made it first: answer with that one
                db.rollback()
                runner.release()
                continue
            except BaseException:
                runner.release()
                raise
            runner.submit(job.id, loaded)
            return True, {"job": job.id, "status": job.status, "progress": 0.0}
    raise Conflict("another solve of this study is being started: try again")


def _job(read_sessions: SessionMaker[Session], job_id: str) -> SolveJob:
    if len(job_id) > 32:  # never a truncated id matching another job
        raise NotFound(f"no solve job {job_id[:40]!r}…")
    with read_sessions() as db:
        job = store.get(db, job_id)
        if job is None:
            raise NotFound(f"no solve job {job_id!r}")
        db.expunge(job)
        return job


def job_status(
    read_sessions: SessionMaker[Session], write_sessions: SessionMaker[Session], job_id: str
) -> dict[str, Any]:
    """A job's body; a job whose process died reads (and is stored) as failed."""
    return job_body(_fresh(write_sessions, _job(read_sessions, job_id)))


def job_result(
    read_sessions: SessionMaker[Session], write_sessions: SessionMaker[Session], job_id: str
) -> bytes:
    """A done job's preview.json text, gzip-compressed as stored; Conflict while queued or
    running, or once failed."""
    job = _fresh(write_sessions, _job(read_sessions, job_id))
    if job.status == SolveJobStatus.FAILED:
        raise Conflict(f"the solve failed: {job.error}")
    if job.status != SolveJobStatus.DONE:
        raise Conflict(
            f"the solve is {job.status} ({job.progress:.0%}): poll /api/admin/jobs/{job.id}"
        )
    with read_sessions() as db:
        body = store.result(db, job.id)
    if body is None:  # pruned between the two reads
        raise NotFound(f"no solve job {job.id!r}")
    return body

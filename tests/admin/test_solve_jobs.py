"""Solve jobs on SQLite and PostgreSQL (docs/studies.md, "Solve jobs"): 202 then polling to done,
the result byte for byte preview.json's, the 200 reuse of a running or done job, 404 / 409 / 422,
a failed solve reported with its message, the stale-heartbeat rule, a participant's prediction
answered while a solve runs, progress that moves on a modest maze, a full queue's 429, a shutdown
failing the jobs it held, old finished jobs pruned, a job started through one app polled through
another on the same database, and one `--workers 2` server."""

from __future__ import annotations

import gzip
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from datetime import timedelta
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from scipy import ndimage
from sqlalchemy import select

from server.app import create_app
from server.clock import utcnow
from server.db.models import SolveJob
from server.settings import ROOT
from server.study import job_store, jobs
from server.study.job_store import FINISHED
from server.study.registry import solver_version
from tests.admin.conftest import (
    ADMIN_PASSWORD,
    ADMIN_TOKEN,
    BEARER,
    SHORT,
    login,
    make_settings,
    new_client,
)
from tests.conftest import free_port
from tests.participant.conftest import prediction

SHORT_TEXT = SHORT.read_text(encoding="utf-8")
JOB_KEYS = {
    "job", "slug", "content_hash", "status", "progress", "message", "error", "created_at",
    "updated_at", "result",
}  # fmt: skip
MAX_CELLS = 100_000  # this module's APP_SOLVE_MAX_CELLS: a 200 x 200 maze is refused


def variant(
    slug: str, *, policies: str = '"mdp_s", "mdp_b", "pred_action"', extra: str = ""
) -> str:
    text = SHORT_TEXT.replace('id = "short-v1"', f'id = "{slug}"', 1)
    text = text.replace('policies = ["mdp_s", "mdp_b", "pred_action"]', f"policies = [{policies}]")
    return extra + text


def with_maze(slug: str, layout: str) -> str:
    """short.toml under slug with its maze S1 replaced by layout."""
    text = variant(slug)
    start = text.index("[mazes.S1]")
    a = text.index('"""', start) + 3
    b = text.index('"""', a)
    return text[:a] + "\n" + layout + "\n" + text[b:]


def random_maze(side: int, seed: int = 0) -> str:
    """A side x side layout: 30% walls, cut to the largest open component, S its cell nearest the
    top left, G the one nearest the bottom right, 10% of the floor slippery."""
    rng = np.random.default_rng(seed)
    open_ = rng.random((side, side)) >= 0.3
    open_[0, :] = open_[-1, :] = open_[:, 0] = open_[:, -1] = False
    labels, _ = ndimage.label(open_)
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    open_ = labels == int(np.argmax(sizes))
    cells = np.flatnonzero(open_)
    r, col = np.unravel_index(cells, open_.shape)
    start, goal = cells[np.argmin(r + col)], cells[np.argmax(r + col)]
    grid = np.where(open_, np.where(rng.random(open_.shape) < 0.1, "~", "."), "#")
    grid.flat[start], grid.flat[goal] = "S", "G"
    return "\n".join("".join(row) for row in grid)


@pytest.fixture(scope="module")
def db_url(module_database_url: str) -> str:
    """One database per backend for the module (its apps share it): tests/conftest.py's."""
    return module_database_url


@pytest.fixture(scope="module")
def app(db_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[FastAPI]:
    tmp = tmp_path_factory.mktemp("jobs-app")
    app = create_app(make_settings(tmp, database_url=db_url, solve_max_cells=MAX_CELLS))
    with TestClient(app):
        yield app


@pytest.fixture
def c(app: FastAPI) -> TestClient:
    return new_client(app)


def create(c: TestClient, text: str) -> str:
    r = c.post("/api/admin/studies", headers=BEARER, json={"config_toml": text})
    assert r.status_code == 201, r.text
    return str(r.json()["slug"])


def poll(c: TestClient, job: str, until: Callable[[dict[str, Any]], bool], timeout: float = 120):  # noqa: ANN201
    deadline = time.monotonic() + timeout
    while True:
        r = c.get(f"/api/admin/jobs/{job}", headers=BEARER)
        assert r.status_code == 200, r.text
        body = r.json()
        if until(body):
            return body
        assert time.monotonic() < deadline, body
        time.sleep(0.05)


def finished(body: dict[str, Any]) -> bool:
    return body["status"] in ("done", "failed")


def test_a_job_runs_to_done_and_its_result_is_the_preview(app: FastAPI, c: TestClient) -> None:
    slug = create(c, variant("jobs-done-v1"))
    r = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)
    assert r.status_code == 202, r.text
    started = r.json()
    assert set(started) == {"job", "status", "progress"}
    assert started["status"] == "queued" and started["progress"] == 0.0
    assert r.headers["location"] == f"/api/admin/jobs/{started['job']}"
    body = poll(c, started["job"], finished)
    assert set(body) == JOB_KEYS
    assert body["status"] == "done", body
    assert body["progress"] == 1.0 and body["error"] is None
    assert body["slug"] == slug
    detail = c.get(f"/api/admin/studies/{slug}", headers=BEARER).json()
    assert body["content_hash"] == detail["content_hash"]
    assert body["result"] == f"/api/admin/jobs/{started['job']}/result.json"
    assert body["message"].startswith("done: 13 (maze, condition) pairs solved in ")
    result = c.get(body["result"], headers=BEARER)
    assert result.status_code == 200
    assert result.headers["content-type"] == "application/json"
    direct = c.get(f"/api/admin/studies/{slug}/preview.json", headers=BEARER)
    assert result.content == direct.content  # the same bytes, not only the same JSON
    # Stored gzip-compressed and sent so to a client that takes gzip (a browser); decompressed
    # for one that does not.
    assert result.headers["content-encoding"] == "gzip"
    with app.state.services.sessionmaker() as db:
        stored = db.scalar(select(SolveJob.result_gz).where(SolveJob.id == started["job"]))
    assert stored is not None and gzip.decompress(stored) == direct.content
    assert len(stored) < len(direct.content) / 3
    with c.stream("GET", body["result"], headers={**BEARER, "Accept-Encoding": "gzip"}) as raw:
        assert b"".join(raw.iter_raw()) == stored
    for refuses in ("identity", "gzip;q=0, identity", "br"):
        plain = c.get(body["result"], headers={**BEARER, "Accept-Encoding": refuses})
        assert "content-encoding" not in plain.headers, refuses
        assert plain.content == direct.content and plain.headers["vary"] == "Accept-Encoding"
    # Done: the same text is not solved again.
    again = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)
    assert again.status_code == 200 and again.json() == body
    # A new text under the slug is a new job.
    text = variant(slug).replace("max_moves = 100", "max_moves = 99", 1)
    assert c.put(
        f"/api/admin/studies/{slug}", headers=BEARER, json={"config_toml": text}
    ).is_success
    fresh = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)
    assert fresh.status_code == 202 and fresh.json()["job"] != started["job"]
    assert poll(c, fresh.json()["job"], finished)["status"] == "done"


def test_unknown_study_and_job_are_404_and_a_too_large_study_422(c: TestClient) -> None:
    assert c.post("/api/admin/studies/no-such-v1/solve", headers=BEARER).status_code == 404
    for url in ("/api/admin/jobs/0123abcd", "/api/admin/jobs/0123abcd/result.json"):
        r = c.get(url, headers=BEARER)
        assert r.status_code == 404 and "0123abcd" in r.json()["detail"]
    # A known job's id with more after it is not that job.
    slug = create(c, variant("jobs-longer-id-v1"))
    job = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER).json()["job"]
    assert c.get(f"/api/admin/jobs/{job}", headers=BEARER).status_code == 200
    assert c.get(f"/api/admin/jobs/{job}0", headers=BEARER).status_code == 404
    poll(c, job, finished)
    slug = create(c, with_maze("jobs-huge-v1", random_maze(200)))
    r = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert "S1: 200 x 200 cells x 6" in detail and "APP_SOLVE_MAX_CELLS" in detail, detail
    assert "100,000" in detail
    # The synchronous preview.json keeps the same limit: a request must not solve it in a
    # request thread either.
    r = c.get(f"/api/admin/studies/{slug}/preview.json", headers=BEARER)
    assert r.status_code == 422 and r.json()["detail"] == detail, r.text


def test_a_running_job_is_reused_409s_and_predictions_still_answered(
    app: FastAPI, c: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    gate = threading.Event()
    real = jobs.preview

    def held(loaded: Any, progress: Any) -> Any:
        progress(0.25, "held by the test")
        deadline = time.monotonic() + 60
        while not gate.is_set():  # the solver's own work meanwhile: a CPU-bound thread
            real(loaded, None)
            assert time.monotonic() < deadline
        return real(loaded, progress)

    monkeypatch.setattr(jobs, "preview", held)
    slug = create(c, variant("jobs-held-v1"))
    r = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)
    assert r.status_code == 202, r.text
    job = r.json()["job"]
    try:
        running = poll(c, job, lambda b: b["message"] == "held by the test", timeout=30)
        assert running["status"] == "running" and running["result"] is None
        assert running["progress"] == pytest.approx(0.25 * jobs.RUNNING_SHARE)
        again = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)
        assert again.status_code == 200 and again.json()["job"] == job
        assert again.json()["status"] == "running"
        early = c.get(f"/api/admin/jobs/{job}/result.json", headers=BEARER)
        assert early.status_code == 409 and "running" in early.json()["detail"]
        # A participant of the served study is answered while the solve holds its thread.
        p = new_client(app)
        assert p.get("/", params={"participant": f"during-{uuid.uuid4().hex[:6]}"}).is_success
        assert p.post("/api/consent", json={}).status_code == 200
        trial = p.get("/api/session").json()["trials"][0]
        t0 = time.perf_counter()
        ack = p.post("/api/predictions", json=prediction(trial, 0))
        assert ack.status_code == 200, ack.text
        assert poll(c, job, lambda b: True)["status"] == "running"  # still held meanwhile
        print(f"prediction during a held solve: {1000 * (time.perf_counter() - t0):.1f} ms")
    finally:
        gate.set()
    assert poll(c, job, finished)["status"] == "done"


def test_a_failed_solve_is_reported_and_started_again(
    c: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    hot = '[conditions.hot]\npolicy = "pred_state"\nsoftmax_tau = 1.0\n'
    slug = create(c, variant("jobs-ill-v1", policies='"mdp_s", "hot"', extra=hot))
    r = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)
    assert r.status_code == 202
    body = poll(c, r.json()["job"], finished)
    assert body["status"] == "failed" and body["result"] is None
    assert body["error"].startswith(f"{slug}.toml: [conditions.hot] policy: pred_state is ")
    assert "ill-defined on maze S1" in body["error"], body["error"]
    failed = c.get(f"/api/admin/jobs/{body['job']}/result.json", headers=BEARER)
    assert failed.status_code == 409 and "ill-defined" in failed.json()["detail"]

    def boom(loaded: Any, progress: Any) -> Any:
        raise RuntimeError("out of cheese")

    monkeypatch.setattr(jobs, "preview", boom)
    slug = create(c, variant("jobs-boom-v1"))
    first = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER).json()["job"]
    body = poll(c, first, finished)
    assert body["status"] == "failed"
    assert body["error"] == "the solver failed: RuntimeError: out of cheese"
    monkeypatch.undo()
    # A failed job is not reused: a new POST solves again.
    r = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)
    assert r.status_code == 202 and r.json()["job"] != first
    assert poll(c, r.json()["job"], finished)["status"] == "done"


def stale_job(app: FastAPI, c: TestClient, slug: str, status: str) -> str:
    """A job row of slug's text as a process that died left it (heartbeat a minute old)."""
    detail = c.get(f"/api/admin/studies/{slug}", headers=BEARER).json()
    job_id = uuid.uuid4().hex
    with app.state.services.sessionmaker() as db:
        db.add(
            SolveJob(
                id=job_id,
                slug=slug,
                content_hash=detail["content_hash"],
                solver_version=solver_version(),
                live_key=job_store.live_key(slug, detail["content_hash"], solver_version()),
                status=status,
                progress=0.4,
                message="solving S1 under mdp_s (1 of 13)",
                owner="gone-host:4242:deadbeef",
                heartbeat=time.time() - jobs.STALE_AFTER_S - 5,
            )
        )
        db.commit()
    return job_id


def test_a_job_whose_process_died_reads_failed_and_a_post_starts_afresh(
    app: FastAPI, c: TestClient
) -> None:
    slug = create(c, variant("jobs-stale-v1"))
    dead = stale_job(app, c, slug, "running")
    body = c.get(f"/api/admin/jobs/{dead}", headers=BEARER).json()
    assert body["status"] == "failed"
    assert body["error"] == "the server stopped during the solve: start it again"
    assert body["progress"] == pytest.approx(0.4)  # what it reached, kept
    with app.state.services.read_sessionmaker() as db:
        row = db.get(SolveJob, dead)
        assert row is not None and row.status == "failed" and row.live_key is None
    r = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)
    assert r.status_code == 202 and r.json()["job"] != dead
    assert poll(c, r.json()["job"], finished)["status"] == "done"
    # A dead queued job met first by a POST (never polled) gives way too.
    slug = create(c, variant("jobs-stale-v2"))
    dead = stale_job(app, c, slug, "queued")
    r = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)
    assert r.status_code == 202 and r.json()["job"] != dead
    assert c.get(f"/api/admin/jobs/{dead}", headers=BEARER).json()["status"] == "failed"
    assert poll(c, r.json()["job"], finished)["status"] == "done"


def test_progress_moves_on_a_modest_maze(
    app: FastAPI, c: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    writes: list[tuple[float, str]] = []
    real = job_store.set_progress

    def recorded(db: Any, job_id: str, progress: float, message: str) -> bool:
        writes.append((progress, message))
        return real(db, job_id, progress, message)

    monkeypatch.setattr(job_store, "set_progress", recorded)
    monkeypatch.setattr(jobs, "PROGRESS_EVERY_S", 0.0)  # every stage written: the sequence seen
    slug = create(c, with_maze("jobs-modest-v1", random_maze(60, seed=1)))
    r = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)
    assert r.status_code == 202
    assert poll(c, r.json()["job"], finished)["status"] == "done"
    fractions = [p for p, _ in writes]
    assert fractions == sorted(fractions), writes
    assert 0.0 <= fractions[0] < 0.1 and fractions[-1] == jobs.RUNNING_SHARE
    messages = [m for _, m in writes]
    assert "solving S1 under mdp_b:urdl (2 of 13)" in messages
    assert "describing S1 under pred_action (6 of 13)" in messages
    assert messages[-1] == "storing the result"
    assert len({round(p, 3) for p in fractions}) >= 20  # one step per stage, not a jump to done


def test_csrf_guards_the_cookie_route(app: FastAPI) -> None:
    admin = new_client(app)
    csrf = login(admin)
    slug = create(admin, variant("jobs-cookie-v1"))
    assert admin.post(f"/api/admin/studies/{slug}/solve").status_code == 403
    r = admin.post(f"/api/admin/studies/{slug}/solve", headers={"X-CSRF-Token": csrf})
    assert r.status_code == 202, r.text
    job = r.json()["job"]
    assert admin.get(f"/api/admin/jobs/{job}").status_code == 200
    anon = new_client(app)
    assert anon.get(f"/api/admin/jobs/{job}", follow_redirects=False).status_code in (401, 303)
    poll(admin, job, finished)


def test_a_job_started_through_one_app_is_polled_through_another(
    app: FastAPI, db_url: str, tmp_path: Path
) -> None:
    """Two apps on one database stand for two worker processes: nothing lives in memory."""
    other = create_app(make_settings(tmp_path, database_url=db_url, solve_max_cells=MAX_CELLS))
    with TestClient(other) as second:
        first = new_client(app)
        slug = create(first, variant("jobs-two-apps-v1"))
        r = first.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)
        assert r.status_code == 202
        job = r.json()["job"]
        assert second.post(f"/api/admin/studies/{slug}/solve", headers=BEARER).json()["job"] == job
        body = poll(second, job, finished)
        assert body["status"] == "done"
        result = second.get(body["result"], headers=BEARER)
        assert result.content == first.get(f"/api/admin/studies/{slug}/preview.json",
                                           headers=BEARER).content  # fmt: skip


@pytest.mark.postgres
def test_two_workers_share_the_job(postgres_db_url: str, tmp_path: Path) -> None:
    """`python -m server --workers 2` on PostgreSQL: start a solve, poll it on fresh connections
    (either worker answers) until done, the result the preview's bytes."""
    port = free_port()
    env = {
        **os.environ,
        "APP_DATABASE_URL": postgres_db_url,
        "APP_STUDY_CONFIG": str(SHORT),
        "APP_DATA_DIR": str(tmp_path / "data"),
        "APP_ADMIN_PASSWORD": ADMIN_PASSWORD,
        "APP_ADMIN_TOKEN": ADMIN_TOKEN,
        "APP_SECRET_KEY": "jobs-test-secret-key-0123456789abcdef",
        "APP_DEBUG": "1",
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "server", "--port", str(port), "--workers", "2",
         "--log-level", "warning"],
        cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    base = f"http://127.0.0.1:{port}"

    def get(path: str) -> httpx.Response:
        with httpx.Client(base_url=base, headers=BEARER, timeout=30) as client:  # a new connection
            return client.get(path)

    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                if get("/livez").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
            assert time.monotonic() < deadline, "the server did not start"
            time.sleep(0.2)
        with httpx.Client(base_url=base, headers=BEARER, timeout=30) as client:
            r = client.post("/api/admin/studies/short-v1/solve")
        assert r.status_code == 202, r.text
        job = r.json()["job"]
        for _ in range(4):  # fresh connections, either worker: the one job, never a second
            with httpx.Client(base_url=base, headers=BEARER, timeout=30) as client:
                again = client.post("/api/admin/studies/short-v1/solve")
            assert again.status_code == 200 and again.json()["job"] == job, again.text
        while True:
            body = get(f"/api/admin/jobs/{job}").json()
            if finished(body):
                break
            assert time.monotonic() < deadline + 120, body
            time.sleep(0.05)
        assert body["status"] == "done", body
        assert (
            get(body["result"]).content == get("/api/admin/studies/short-v1/preview.json").content
        )
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def held_preview(gate: threading.Event) -> Callable[[Any, Any], Any]:
    """A preview that reports progress until gate is set (or the runner stops it), then solves."""
    real = jobs.preview

    def held(loaded: Any, progress: Any) -> Any:
        deadline = time.monotonic() + 60
        while not gate.wait(0.02):
            progress(0.1, "held by the test")
            assert time.monotonic() < deadline
        return real(loaded, progress)

    return held


def test_a_full_queue_answers_429(
    app: FastAPI, c: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    gate = threading.Event()
    monkeypatch.setattr(jobs, "preview", held_preview(gate))
    runner = app.state.services.solve_runner
    started = []
    try:
        for i in range(runner.capacity):
            slug = create(c, variant(f"jobs-queue-{i}-v1"))
            r = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)
            assert r.status_code == 202, r.text
            started.append(r.json()["job"])
        slug = create(c, variant("jobs-queue-full-v1"))
        r = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)
        assert r.status_code == 429 and r.headers["retry-after"] == "5", r.text
        statuses = [poll(c, j, lambda b: True)["status"] for j in started]
        assert statuses.count("queued") >= runner.capacity - runner.workers, statuses
    finally:
        gate.set()
    assert all(poll(c, j, finished)["status"] == "done" for j in started)
    r = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)  # room again
    assert r.status_code == 202
    assert poll(c, r.json()["job"], finished)["status"] == "done"


def test_a_shutdown_fails_the_jobs_it_held(
    app: FastAPI, db_url: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    gate = threading.Event()
    monkeypatch.setattr(jobs, "preview", held_preview(gate))
    c = new_client(app)
    slug = create(c, variant("jobs-shutdown-v1"))
    other = create_app(make_settings(tmp_path, database_url=db_url, solve_max_cells=MAX_CELLS))
    with TestClient(other) as second:
        job = second.post(f"/api/admin/studies/{slug}/solve", headers=BEARER).json()["job"]
        poll(c, job, lambda b: b["status"] == "running", timeout=30)
    # The other app's lifespan ended: its running solve stopped at its next stage.
    gate.set()
    body = c.get(f"/api/admin/jobs/{job}", headers=BEARER).json()
    assert body["status"] == "failed"
    assert body["error"] == "the server stopped during the solve: start it again"
    r = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)
    assert r.status_code == 202 and r.json()["job"] != job
    assert poll(c, r.json()["job"], finished)["status"] == "done"


def test_old_finished_jobs_are_pruned_when_a_job_starts(app: FastAPI, c: TestClient) -> None:
    old = utcnow() - jobs.KEEP_FOR - timedelta(minutes=1)
    ids = {"old": [uuid.uuid4().hex for _ in range(3)], "new": []}
    with app.state.services.sessionmaker() as db:
        # Finished jobs of earlier tests count too: enough recent ones to pass KEEP_FINISHED.
        ids["new"] = [uuid.uuid4().hex for _ in range(jobs.KEEP_FINISHED + 2)]
        for kind, when in (("old", old), ("new", utcnow())):
            for job_id in ids[kind]:
                db.add(
                    SolveJob(
                        id=job_id, slug="pruned-v1", content_hash="0" * 64, solver_version="t",
                        status="failed", error="x", owner="t", heartbeat=0.0,
                        created_at=when, updated_at=when,
                    )
                )  # fmt: skip
        db.commit()
    slug = create(c, variant("jobs-prune-v1"))
    r = c.post(f"/api/admin/studies/{slug}/solve", headers=BEARER)
    assert r.status_code == 202
    with app.state.services.read_sessionmaker() as db:
        before = select(SolveJob.id).where(  # (the new job may finish meanwhile: not counted)
            SolveJob.status.in_(FINISHED), SolveJob.id != r.json()["job"]
        )
        left = set(db.scalars(before).all())
    assert not left & set(ids["old"]), "finished jobs older than KEEP_FOR are deleted"
    assert len(left) == jobs.KEEP_FINISHED, len(left)  # the newest KEEP_FINISHED only
    assert c.get(f"/api/admin/jobs/{ids['old'][0]}", headers=BEARER).status_code == 404
    assert poll(c, r.json()["job"], finished)["status"] == "done"


def test_a_result_stored_before_result_gz_is_still_served(app: FastAPI, c: TestClient) -> None:
    """A job a release before result_gz finished holds its body in `result` (text): served."""
    job_id = uuid.uuid4().hex
    body = '{"mazes": {}}'
    with app.state.services.sessionmaker() as db:
        db.add(SolveJob(id=job_id, slug="short-v1", content_hash="0" * 64, solver_version="old",
                        status="done", progress=1.0, message="done", result=body, owner="old",
                        heartbeat=time.time()))  # fmt: skip
        db.commit()
    r = c.get(f"/api/admin/jobs/{job_id}/result.json", headers=BEARER)
    assert r.status_code == 200 and r.content == body.encode(), r.text

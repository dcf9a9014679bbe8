"""create_app(settings): the one place the app is put together: services, routers, middleware,
error handlers, and the one lifespan (tables, the study solved, the admin credential)."""

from __future__ import annotations

import gc
import hashlib
import inspect
import logging
from collections.abc import AsyncIterator, Sequence
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import sqlalchemy.exc
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates
from starlette.concurrency import run_in_threadpool

from server import health, middleware
from server.admin import api as admin_api
from server.admin import auth, studies_pages
from server.admin import jobs as admin_jobs
from server.admin import pages as admin_pages
from server.admin import studies as admin_studies
from server.admin.throttle import make_throttles
from server.db import engine as dbengine
from server.db import faults
from server.db.models import StudyStatus
from server.db.writer import CommitFailed, Writer
from server.deps import Services
from server.errors import FieldError, Incomplete, StoreError, TooManyRequests
from server.middleware import docs_kwargs
from server.participant import pages as participant_pages
from server.participant import routes as participant_routes
from server.participant.cache import HotPathCache
from server.participant.entry_limit import EntryLimiter
from server.participant.links import Links
from server.settings import Settings
from server.study import catalog
from server.study.config import ConfigError, LoadedConfig
from server.study.files import load_study_files
from server.study.jobs import SolveRunner
from server.study.runtime import StudyRuntime
from server.study.served import ServedStudies, solved_runtime

log = logging.getLogger(__name__)

STUDY_PATH = "/s/{slug}"  # a study's participant pages and API (docs/studies.md)


def asset_version(static_dir: Path) -> str:
    """A short hash of the static files' names, sizes and mtimes: the page's cache-busting tag."""
    h = hashlib.sha256()
    if static_dir.is_dir():
        for p in sorted(static_dir.rglob("*")):
            if p.is_file():
                st = p.stat()
                h.update(f"{p.relative_to(static_dir)}:{st.st_size}:{st.st_mtime_ns};".encode())
    return h.hexdigest()[:12]


def telemetry_off() -> dict[str, Any]:
    """FastAPI() arguments turning its native OpenTelemetry hooks off: nothing here exports
    telemetry, and asking on every request whether a provider is configured cost about 5% of a
    request (docs/benchmarks.md, Load). Older FastAPI versions have no such hooks."""
    if "telemetry" not in inspect.signature(FastAPI.__init__).parameters:
        return {}
    return {"telemetry": {"tracing": False, "metrics": False, "logs": False}}


def file_runtime(services: Services, loaded: LoadedConfig) -> StudyRuntime:
    """A study file's runtime (solved, its studies row) and its registry row."""
    with services.sessionmaker() as db:
        runtime = solved_runtime(db, loaded)
        catalog.register_file_study(db, loaded)
    return runtime


def warn_of_retired_files(services: Services, named: set[str]) -> None:
    """A file study no longer named by APP_STUDY_CONFIG is still served from its stored text
    (links already sent keep working, its data stays): say so at every start, so that it is
    closed on purpose rather than left open by accident."""
    with services.sessionmaker() as db:
        for entry in catalog.entries(db):
            if entry.source == catalog.SOURCE_FILE and entry.slug not in named:
                if entry.status in (StudyStatus.OPEN, StudyStatus.PAUSED):
                    log.warning(
                        "study %s came from a file APP_STUDY_CONFIG no longer names; it is "
                        "still %s and served from its stored text (close it on /admin/studies "
                        "to stop it)",
                        entry.slug,
                        entry.status,
                    )


def startup(
    services: Services, loaded: LoadedConfig, others: Sequence[LoadedConfig] = ()
) -> StudyRuntime:
    """Tables, every study file solved and registered (the default one and the others of a
    folder), the admin credential; the default study's frozen runtime."""
    dbengine.create_tables(services.engine)
    runtime = file_runtime(services, loaded)
    for other in others:
        assert services.served is not None
        services.served.put(file_runtime(services, other))
    warn_of_retired_files(services, {loaded.config_id, *(o.config_id for o in others)})
    auth.bootstrap_admin(services.sessionmaker, services.settings)
    log.info(
        "study %s (sha256 %s…) ready, database %s",
        loaded.config_id,
        loaded.content_hash[:12],
        services.engine.url.render_as_string(hide_password=True),
    )
    return runtime


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(StoreError)
    async def _store_error(_request: Request, exc: StoreError) -> JSONResponse:
        content: dict[str, object] = {"detail": exc.message}
        if isinstance(exc, FieldError):
            content = {
                "detail": [{"loc": ["body", exc.field], "msg": exc.message, "type": "value_error"}],
                "message": exc.message,
            }
        elif isinstance(exc, Incomplete):
            content["missing"] = exc.missing
        headers = None
        if isinstance(exc, TooManyRequests):
            headers = {"Retry-After": str(exc.retry_after)}
        return JSONResponse(content, status_code=exc.status_code, headers=headers)

    @app.exception_handler(CommitFailed)
    async def _commit_failed(_request: Request, _exc: CommitFailed) -> JSONResponse:
        # Nothing of the batch was acknowledged: the client's outbox sends it again (same ids).
        return JSONResponse(
            {"detail": "not stored (database error): send it again"},
            status_code=503,
            headers={"Cache-Control": "no-store", "Retry-After": "1"},
        )

    @app.exception_handler(sqlalchemy.exc.DBAPIError)
    async def _database_error(_request: Request, exc: sqlalchemy.exc.DBAPIError) -> JSONResponse:
        # A fault outside the writer (an admin write, a read): 503, the reason logged in one
        # line (no statement, no parameters); anything else stays a 500 with its traceback.
        if not faults.is_fault(exc):
            raise exc
        log.error("database fault: %s", faults.reason(exc))
        return JSONResponse(
            {"detail": "the database is unavailable: try again shortly"},
            status_code=503,
            headers={"Cache-Control": "no-store", "Retry-After": "1"},
        )

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            {"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")}
            for e in exc.errors()
        ]
        first = errors[0] if errors else {"loc": [], "msg": "invalid request"}
        field = ".".join(str(p) for p in first["loc"] if p != "body") or "body"
        message = f"{field}: {first['msg']}"
        raw = exc.errors()[0] if errors else {}
        if raw.get("type") == "json_invalid":  # loc is (body, offset): say what is wrong
            message = f"body: {first['msg']}: {raw.get('ctx', {}).get('error', '')}"
        return JSONResponse({"detail": errors, "message": message}, status_code=422)


def freeze_startup_objects() -> None:
    """Puts what startup made (solved policies, config, modules: about 250,000 objects) out of
    the cyclic garbage collector's reach. Each full collection then scans only what requests
    made: about 1 ms instead of about 100 ms, a pause that stalled every request in flight
    (docs/benchmarks.md, Load). Only for a process that serves one app for its whole life: a
    frozen object is still freed by reference counting, but a frozen cycle never is."""
    gc.collect()
    gc.freeze()


def make_services(settings: Settings) -> Services:
    engine = dbengine.make_engine(
        settings.database_url, busy_timeout_ms=settings.sqlite_busy_timeout_ms
    )
    write_sessions, read_sessions = dbengine.make_sessionmakers(engine)
    login_throttle, token_throttle = make_throttles(engine, settings.rate_limit_storage)
    return Services(
        settings=settings,
        engine=engine,
        sessionmaker=write_sessions,
        read_sessionmaker=read_sessions,
        writer=Writer(engine),
        hot_cache=HotPathCache(),
        templates=Jinja2Templates(directory=str(settings.templates_dir)),
        asset_version=asset_version(settings.static_dir),
        login_throttle=login_throttle,
        token_throttle=token_throttle,
        links=Links(settings.secret_key.get_secret_value() if settings.secret_key else ""),
        entry_limiter=EntryLimiter(settings.entry_rate),
        served=ServedStudies(write_sessions),
        solve_runner=SolveRunner(write_sessions, workers=settings.solve_workers),
    )


def create_app(settings: Settings, *, freeze_gc: bool = False) -> FastAPI:
    """The app for `settings`; raises ConfigError at once if the study config is invalid.

    freeze_gc: after startup, freeze_startup_objects() (`python -m server` does; tests, which
    make many apps in one process, do not)."""
    loaded, others = load_study_files(settings.study_config, settings.default_study)
    services = make_services(settings)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        try:
            services.started(await run_in_threadpool(startup, services, loaded, others))
        except ConfigError as e:  # a condition ill-defined on a maze: only the solve can tell
            log.error("cannot start: %s", e)
            raise
        services.writer.start()
        if freeze_gc:
            freeze_startup_objects()
        try:
            yield
        finally:
            await run_in_threadpool(services.writer.stop)
            await run_in_threadpool(services.solve_runner.stop)
            services.engine.dispose()

    app = FastAPI(
        title=loaded.config.study.title,
        lifespan=lifespan,
        **docs_kwargs(settings.debug),
        **telemetry_off(),
    )
    app.state.services = services
    app.mount(
        "/static", StaticFiles(directory=str(settings.static_dir), check_dir=False), name="static"
    )
    _install_error_handlers(app)
    app.include_router(participant_pages.router)
    app.include_router(participant_routes.router)
    # Every study at /s/{slug}/ (its API at /s/{slug}/api/…): the same routes, the study taken
    # from the path (server/participant/scope.py); documented in docs/api.md, not repeated in
    # the OpenAPI schema.
    app.include_router(participant_pages.router, prefix=STUDY_PATH, include_in_schema=False)
    app.include_router(participant_routes.router, prefix=STUDY_PATH, include_in_schema=False)
    app.include_router(admin_pages.router)
    app.include_router(admin_api.router)
    app.include_router(admin_api.study_router, prefix=admin_api.STUDY_PREFIXES[0])
    app.include_router(
        admin_api.study_router, prefix=admin_api.STUDY_PREFIXES[1], include_in_schema=False
    )
    app.include_router(studies_pages.router)  # before /{slug}: POST /validate is its own route
    app.include_router(admin_studies.router)
    app.include_router(admin_jobs.router)
    app.include_router(health.router)
    middleware.install(app, debug=settings.debug, trusted_proxies=settings.trusted_proxy_list)
    return app

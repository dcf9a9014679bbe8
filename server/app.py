"""create_app(settings): engine, sessions, templates, static files, routers, startup lifespan."""

from __future__ import annotations

import gc
import hashlib
import inspect
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib import metadata
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates
from starlette.concurrency import run_in_threadpool

from server import db as dbmod
from server import middleware, predictions, store
from server.middleware import docs_kwargs
from server.routes import admin, admin_api, pages, participant
from server.runtime import build_runtime, solve_all
from server.settings import Settings
from server.study_config import LoadedConfig, load_config
from server.writer import CommitFailed, Writer

log = logging.getLogger(__name__)


def solver_version() -> str:
    try:
        return metadata.version("predictability-lab")
    except metadata.PackageNotFoundError:
        return "unknown"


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


def _startup(app: FastAPI, settings: Settings, loaded: LoadedConfig) -> None:
    """Tables, every policy solved, the studies row, then the frozen runtime on app.state."""
    dbmod.create_tables(app.state.engine)
    solutions = solve_all(loaded)
    with app.state.sessionmaker() as db:
        study_id = store.record_study(
            db,
            config_id=loaded.config_id,
            content_hash=loaded.content_hash,
            config_text=loaded.text,
            solver_version=solver_version(),
        )
    app.state.runtime = build_runtime(loaded, solutions, study_id)
    log.info(
        "study %s (sha256 %s…) ready, database %s",
        loaded.config_id,
        loaded.content_hash[:12],
        app.state.engine.url.render_as_string(hide_password=True),
    )


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(store.StoreError)
    async def _store_error(_request: Request, exc: store.StoreError) -> JSONResponse:
        content: dict[str, object] = {"detail": exc.message}
        if isinstance(exc, store.FieldError):
            content = {
                "detail": [{"loc": ["body", exc.field], "msg": exc.message, "type": "value_error"}],
                "message": exc.message,
            }
        elif isinstance(exc, store.Incomplete):
            content["missing"] = exc.missing
        return JSONResponse(content, status_code=exc.status_code)

    @app.exception_handler(CommitFailed)
    async def _commit_failed(_request: Request, _exc: CommitFailed) -> JSONResponse:
        # Nothing of the batch was acknowledged: the client's outbox sends it again (same ids).
        return JSONResponse(
            {"detail": "not stored (database error): send it again"},
            status_code=503,
            headers={"Cache-Control": "no-store"},
        )

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            {"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")}
            for e in exc.errors()
        ]
        first = errors[0] if errors else {"loc": [], "msg": "invalid request"}
        field = ".".join(str(p) for p in first["loc"] if p != "body") or "body"
        return JSONResponse(
            {"detail": errors, "message": f"{field}: {first['msg']}"}, status_code=422
        )


def _add_routers(app: FastAPI) -> None:
    """Every router of the app. Other engineers add theirs here (admin: one line each)."""
    app.include_router(pages.router)
    app.include_router(participant.router)
    # ---- admin routers (server/routes/admin*.py) go below this line ----
    app.include_router(admin.router)
    app.include_router(admin_api.router)


def _add_middleware(app: FastAPI, settings: Settings) -> None:
    """Middleware, outermost last. The hardening engineer adds server/middleware.py here."""
    # ---- middleware (server/middleware.py) goes below this line ----
    middleware.install(app, debug=settings.debug)


def freeze_startup_objects() -> None:
    """Puts what startup made (solved policies, config, modules: about 250,000 objects) out of
    the cyclic garbage collector's reach. Each full collection then scans only what requests
    made: about 1 ms instead of about 100 ms, a pause that stalled every request in flight
    (docs/benchmarks.md, Load). Only for a process that serves one app for its whole life: a
    frozen object is still freed by reference counting, but a frozen cycle never is."""
    gc.collect()
    gc.freeze()


def create_app(settings: Settings, *, freeze_gc: bool = False) -> FastAPI:
    """The app for `settings`; raises ConfigError at once if the study config is invalid.

    freeze_gc: after startup, freeze_startup_objects() (`python -m server` does; tests, which
    make many apps in one process, do not)."""
    loaded = load_config(settings.study_config)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await run_in_threadpool(_startup, app, settings, loaded)
        app.state.writer.start()
        if freeze_gc:
            freeze_startup_objects()
        try:
            yield
        finally:
            await run_in_threadpool(app.state.writer.stop)
            app.state.engine.dispose()

    app = FastAPI(
        title=loaded.config.study.title,
        lifespan=lifespan,
        **docs_kwargs(settings.debug),
        **telemetry_off(),
    )
    engine = dbmod.make_engine(
        settings.database_url, busy_timeout_ms=settings.sqlite_busy_timeout_ms
    )
    write_sessions, read_sessions = dbmod.make_sessionmakers(engine)
    app.state.settings = settings
    app.state.engine = engine
    app.state.sessionmaker = write_sessions
    app.state.read_sessionmaker = read_sessions
    app.state.writer = Writer(engine)  # every participant write: group commit (server/writer.py)
    app.state.hot_cache = predictions.HotPathCache()
    app.state.loaded_config = loaded
    app.state.templates = Jinja2Templates(directory=str(settings.templates_dir))
    app.state.asset_version = asset_version(settings.static_dir)
    app.mount(
        "/static", StaticFiles(directory=str(settings.static_dir), check_dir=False), name="static"
    )
    _install_error_handlers(app)
    _add_routers(app)
    _add_middleware(app, settings)
    return app

"""`python -m server [--host H] [--port P] [--workers N]`: serve the study with uvicorn.

Proxy headers are handled by the app itself (APP_TRUSTED_PROXIES, server/middleware.py), never by
uvicorn's defaults (which believe 127.0.0.1); the request head is bounded in size and in time
(server/protocol.py); log lines escape what a client sent (server/logs.py).
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import Any

import uvicorn
from pydantic import ValidationError

from server import logs
from server.app import create_app
from server.protocol import protocol_factory
from server.settings import Settings
from server.study.config import ConfigError

log = logging.getLogger("server")


def startup_error(exc: Exception) -> str:
    """One line for a refused start (pydantic's own message spans several)."""
    if isinstance(exc, ValidationError):
        first = exc.errors(include_url=False)[0]
        where = ".".join(str(p) for p in first.get("loc", ()))
        message = str(first.get("msg", "")).removeprefix("Value error, ")
        return logs.escape(f"{where}: {message}" if where else message)
    return logs.escape(str(exc))


def uvicorn_options(settings: Settings, args: argparse.Namespace) -> dict[str, Any]:
    """What every uvicorn.run gets: address, logging, no proxy headers, the bounded protocol."""
    return {
        "host": args.host,
        "port": args.port,
        "log_level": args.log_level,
        "log_config": logs.log_config(args.log_level),
        "proxy_headers": False,
        "http": protocol_factory(settings.max_header_bytes, settings.header_timeout_s),
        "timeout_keep_alive": settings.keep_alive_timeout_s,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m server", description=__doc__)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8000)
    parser.add_argument("--log-level", default="info")
    parser.add_argument(
        "--workers", type=int, default=1, help="uvicorn worker processes (PostgreSQL deployments)"
    )
    args = parser.parse_args(argv)
    logs.configure(args.log_level)
    try:
        settings = Settings()
        app = create_app(settings, freeze_gc=True)
    except (ConfigError, ValueError) as e:
        log.error("cannot start: %s", startup_error(e))
        return 2
    log.info("participant URL: http://%s:%d/?participant=ID", args.host, args.port)
    options = uvicorn_options(settings, args)
    if args.workers > 1:
        # Each worker runs its own lifespan: a password generated at first start would differ
        # between workers, so several workers need the password given.
        if not settings.admin_password:
            log.error("cannot start: --workers > 1 needs APP_ADMIN_PASSWORD")
            return 2
        if settings.is_sqlite:
            log.warning("several workers on SQLite share one write lock; PostgreSQL scales better")
        uvicorn.run("server.__main__:app_from_env", factory=True, workers=args.workers, **options)
        return 0
    uvicorn.run(app, **options)
    return 0


def app_from_env() -> object:
    """The app of one uvicorn worker, from the APP_* environment (``--workers`` > 1)."""
    return create_app(Settings(), freeze_gc=True)


if __name__ == "__main__":
    sys.exit(main())

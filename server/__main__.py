"""`python -m server [--host H] [--port P] [--workers N]`: serve the study with uvicorn."""

from __future__ import annotations

import argparse
import logging
import sys

import uvicorn

from server.app import create_app
from server.settings import Settings
from server.study.config import ConfigError

log = logging.getLogger("server")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m server", description=__doc__)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8000)
    parser.add_argument("--log-level", default="info")
    parser.add_argument(
        "--workers", type=int, default=1, help="uvicorn worker processes (PostgreSQL deployments)"
    )
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    try:
        settings = Settings()
        app = create_app(settings, freeze_gc=True)
    except (ConfigError, ValueError) as e:
        log.error("cannot start: %s", e)
        return 2
    log.info("participant URL: http://%s:%d/?participant=ID", args.host, args.port)
    if args.workers > 1:
        # Each worker runs its own lifespan: a password generated at first start would differ
        # between workers, so several workers need the password given.
        if not settings.admin_password:
            log.error("cannot start: --workers > 1 needs APP_ADMIN_PASSWORD")
            return 2
        if settings.is_sqlite:
            log.warning("several workers on SQLite share one write lock; PostgreSQL scales better")
        uvicorn.run(
            "server.__main__:app_from_env",
            factory=True,
            workers=args.workers,
            host=args.host,
            port=args.port,
            log_level=args.log_level,
            proxy_headers=True,
        )
        return 0
    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level, proxy_headers=True)
    return 0


def app_from_env() -> object:
    """The app of one uvicorn worker, from the APP_* environment (``--workers`` > 1)."""
    return create_app(Settings(), freeze_gc=True)


if __name__ == "__main__":
    sys.exit(main())

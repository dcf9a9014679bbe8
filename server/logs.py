"""Log lines a client cannot forge: control characters in a record's message (a path's decoded
%0A, a header value) are written as escapes, and a traceback's lines are indented, so every line
that starts at column 0 is a record the server wrote. `python -m server` installs these formatters
for its own loggers and uvicorn's (log_config), in every worker process.
"""

from __future__ import annotations

import logging
from typing import Any

from uvicorn.logging import AccessFormatter, DefaultFormatter

# C0 and C1 controls, DEL, and the Unicode line and paragraph separators.
_ESCAPES = {
    code: f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"
    for code in [*range(0x20), *range(0x7F, 0xA0), 0x2028, 0x2029]
}
_ESCAPES.update({ord("\n"): "\\n", ord("\r"): "\\r", ord("\t"): "\\t"})

FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def escape(text: str) -> str:
    """`text` on one line: every control character as an escape."""
    return text.translate(_ESCAPES)


class _Escaping(logging.Formatter):
    def formatMessage(self, record: logging.LogRecord) -> str:  # noqa: N802 - logging's name
        return escape(super().formatMessage(record))

    def formatException(self, ei: Any) -> str:  # noqa: N802 - logging's name
        return _indent(super().formatException(ei))

    def formatStack(self, stack_info: str) -> str:  # noqa: N802 - logging's name
        return _indent(super().formatStack(stack_info))


def _indent(text: str) -> str:
    return "\n".join("    " + escape(line) for line in text.splitlines())


class EscapingFormatter(_Escaping):
    """The server's own records."""


class EscapingDefaultFormatter(_Escaping, DefaultFormatter):
    """uvicorn.error's records."""


class EscapingAccessFormatter(_Escaping, AccessFormatter):
    """uvicorn.access's records: the request line holds the client's path and query."""


def log_config(level: str) -> dict[str, Any]:
    """A logging.config dict for uvicorn (which applies it in each worker): every logger, root
    included, to stderr through an escaping formatter."""
    level = level.upper()
    return {
        "version": 1,
        "disable_existing_loggers": False,
        "formatters": {
            "server": {"()": f"{__name__}.EscapingFormatter", "fmt": FORMAT},
            "default": {
                "()": f"{__name__}.EscapingDefaultFormatter",
                "fmt": "%(asctime)s %(levelprefix)s %(message)s",
                "use_colors": False,
            },
            "access": {
                "()": f"{__name__}.EscapingAccessFormatter",
                "fmt": '%(asctime)s %(levelprefix)s %(client_addr)s - "%(request_line)s" '
                "%(status_code)s",
                "use_colors": False,
            },
        },
        "handlers": {
            "server": {
                "class": "logging.StreamHandler",
                "formatter": "server",
                "stream": "ext://sys.stderr",
            },
            "default": {
                "class": "logging.StreamHandler",
                "formatter": "default",
                "stream": "ext://sys.stderr",
            },
            "access": {
                "class": "logging.StreamHandler",
                "formatter": "access",
                "stream": "ext://sys.stdout",
            },
        },  # fmt: skip
        "loggers": {
            "uvicorn": {"handlers": ["default"], "level": level, "propagate": False},
            "uvicorn.error": {"level": level},
            "uvicorn.access": {"handlers": ["access"], "level": level, "propagate": False},
        },
        "root": {"handlers": ["server"], "level": level},
    }


def configure(level: str) -> None:
    """The same configuration for the process that parses the command line."""
    import logging.config

    logging.config.dictConfig(log_config(level))

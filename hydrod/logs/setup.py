"""structlog configuration: JSON lines on stderr for journald, a readable console on a tty.

The standard library's ``logging`` (python-can, asyncio, ...) is routed through the same
renderer, so every line on stderr has one format.
"""

from __future__ import annotations

import logging
import sys
from typing import Any

import structlog

_LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING,
           "error": logging.ERROR, "critical": logging.CRITICAL}


def configure_logging(*, json: bool | None = None, level: str = "info") -> None:
    """Configure structlog (and stdlib logging) to write to stderr.

    ``json=None`` chooses automatically: the console renderer when stderr is a tty, JSON
    lines otherwise (systemd's journal). ``level`` is one of debug, info, warning, error,
    critical. Safe to call more than once (the last call wins).
    """
    try:
        numeric = _LEVELS[level.lower()]
    except (KeyError, AttributeError):
        raise ValueError(
            f"level: {level!r} is not one of {', '.join(_LEVELS)}"
        ) from None
    use_json = (not sys.stderr.isatty()) if json is None else json

    shared: list[Any] = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
        structlog.processors.StackInfoRenderer(),
    ]
    renderer: Any
    if use_json:
        shared.append(structlog.processors.format_exc_info)
        renderer = structlog.processors.JSONRenderer()
    else:
        renderer = structlog.dev.ConsoleRenderer(colors=sys.stderr.isatty())

    structlog.configure(
        processors=[*shared, renderer],
        wrapper_class=structlog.make_filtering_bound_logger(numeric),
        # Look stderr up at each write so that pytest's capture and redirects work.
        logger_factory=_StderrLoggerFactory(),
        cache_logger_on_first_use=False,
    )

    handler = logging.StreamHandler()
    handler.setFormatter(
        structlog.stdlib.ProcessorFormatter(
            foreign_pre_chain=[*shared, structlog.stdlib.add_logger_name],
            processors=[structlog.stdlib.ProcessorFormatter.remove_processors_meta, renderer],
        )
    )
    root = logging.getLogger()
    for old in [h for h in root.handlers if getattr(h, "_hydrod", False)]:
        root.removeHandler(old)
    handler._hydrod = True  # type: ignore[attr-defined]
    root.addHandler(handler)
    root.setLevel(numeric)


class _StderrLogger:
    """Writes each rendered line to the current ``sys.stderr``."""

    def msg(self, message: str) -> None:
        stream = sys.stderr
        stream.write(message + "\n")
        stream.flush()

    log = debug = info = warn = warning = error = critical = exception = fatal = msg


class _StderrLoggerFactory:
    def __call__(self, *args: Any) -> _StderrLogger:
        return _StderrLogger()

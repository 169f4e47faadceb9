"""structlog configuration: JSON lines on stderr for journald, a readable console on a tty.

The standard library's ``logging`` (python-can, asyncio, ...) is routed through the same
renderer, so every line on stderr has one format.
"""

from __future__ import annotations

import logging
import os
import sys
from typing import Any

import structlog

_LEVELS = {
    "debug": logging.DEBUG,
    "info": logging.INFO,
    "warning": logging.WARNING,
    "error": logging.ERROR,
    "critical": logging.CRITICAL,
}
#: syslog priorities of the levels: journald reads a "<N>" line prefix as the priority
#: (SyslogLevelPrefix=, on by default), so `journalctl -p err` lists the faults.
_SYSLOG_PRIORITY = {
    "debug": 7,
    "info": 6,
    "warning": 4,
    "warn": 4,
    "error": 3,
    "critical": 2,
    "exception": 3,
}
_json_mode = False


def json_mode() -> bool:
    """Whether stderr carries JSON lines (the last configure_logging's choice): then every line
    must be a JSON object, and a plain-text message is a field of one."""
    return _json_mode


def stderr_is_journal() -> bool:
    """stderr is connected to journald: systemd says so in $JOURNAL_STREAM (device:inode)."""
    stream = os.environ.get("JOURNAL_STREAM", "")
    dev, _, ino = stream.partition(":")
    if not (dev.isdigit() and ino.isdigit()):
        return False
    try:
        st = os.fstat(sys.stderr.fileno())
    except (OSError, ValueError, AttributeError):
        return False
    return (st.st_dev, st.st_ino) == (int(dev), int(ino))


class _SyslogPrefixed:
    """The renderer's line with journald's "<priority>" prefix."""

    def __init__(self, renderer: Any) -> None:
        self.renderer = renderer

    def __call__(self, logger: Any, name: str, event_dict: Any) -> str:
        level = str(event_dict.get("level", name)).lower()
        line = self.renderer(logger, name, event_dict)
        return f"<{_SYSLOG_PRIORITY.get(level, 6)}>{line}"


def configure_logging(*, json: bool | None = None, level: str = "info") -> bool:
    """Configure structlog (and stdlib logging) to write to stderr; returns whether JSON.

    ``json=None`` chooses automatically: the console renderer when stderr is a tty, JSON
    lines otherwise (systemd's journal). ``level`` is one of debug, info, warning, error,
    critical. Safe to call more than once (the last call wins). When stderr is journald's
    stream each line carries its syslog priority prefix (journald strips it).
    """
    global _json_mode
    try:
        numeric = _LEVELS[level.lower()]
    except (KeyError, AttributeError):
        raise ValueError(f"level: {level!r} is not one of {', '.join(_LEVELS)}") from None
    use_json = (not sys.stderr.isatty()) if json is None else json
    _json_mode = use_json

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
    if stderr_is_journal():
        renderer = _SyslogPrefixed(renderer)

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
    return use_json


def say_error(log: Any, event: str, text: str, **fields: Any) -> None:
    """An error the user must read, once: a JSON line with the text as `message` when stderr
    carries JSON, else the plain text line alone (not also a console log line)."""
    if _json_mode:
        log.error(event, message=text, **fields)
    else:
        print(text, file=sys.stderr, flush=True)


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

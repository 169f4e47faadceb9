"""Run logging: the crash-safe MCAP run logger, readers that survive truncation, structlog setup."""

from hydrod.logs.mcap_log import (
    EVENT_TOPIC,
    SAMPLE_TOPIC,
    TIMING_TOPIC,
    RunLogger,
    RunLoggerError,
    collect_versions,
)
from hydrod.logs.read import LogReadError, RecoverResult, RunData, read_run, recover
from hydrod.logs.setup import configure_logging

__all__ = [
    "EVENT_TOPIC",
    "SAMPLE_TOPIC",
    "TIMING_TOPIC",
    "LogReadError",
    "RecoverResult",
    "RunData",
    "RunLogger",
    "RunLoggerError",
    "collect_versions",
    "configure_logging",
    "read_run",
    "recover",
]

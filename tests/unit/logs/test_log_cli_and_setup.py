"""Specification of `hydrod log recover|info` and of the structlog configuration."""

from __future__ import annotations

import json
import logging
import os
import stat
from pathlib import Path

import pytest
import structlog
from mcap.reader import make_reader

from hydrod.cli import main
from hydrod.logs import RunLogger, configure_logging, recover
from hydrod.logs.schemas import tuple_logger

T0_NS = 1_765_000_000_000_000_000


def _truncated_log(tmp_path: Path, n: int = 120) -> Path:
    logger = RunLogger(
        tmp_path / "logs", **tuple_logger(["cycle", "y_mm"]), metadata={}, chunk_bytes=512
    )
    for k in range(n):
        logger.log_sample(T0_NS + k * 100_000_000, [k, 0.01 * k])
    logger.close()
    data = logger.paths[0].read_bytes()
    cut = tmp_path / "crashed.mcap"
    cut.write_bytes(data[: len(data) // 2])
    return cut


def test_log_recover_writes_a_complete_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`hydrod log recover FILE` writes FILE.recovered.mcap, readable by make_reader."""
    cut = _truncated_log(tmp_path)
    assert main(["log", "recover", str(cut)]) == 0
    out = capsys.readouterr().out
    assert "truncated" in out and "messages recovered" in out
    fixed = tmp_path / "crashed.recovered.mcap"
    with open(fixed, "rb") as f:
        n = sum(1 for _ in make_reader(f).iter_messages())
    assert 0 < n < 120
    assert main(["log", "recover", str(cut), "-o", str(fixed)]) == 1  # refuses to overwrite
    assert "already exists" in capsys.readouterr().err


def test_log_info_json_reports_truncation_and_counts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`hydrod log info --json` names the truncated file and counts what was read."""
    cut = _truncated_log(tmp_path)
    assert main(["log", "info", str(cut), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["truncated"] is True
    assert info["files"][0]["truncated"] is True
    assert 0 < info["samples"] < 120
    assert info["sample_fields"] == ["cycle", "y_mm"]


@pytest.mark.parametrize("action", ["recover", "info"])
def test_log_commands_reject_missing_and_non_mcap_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], action: str
) -> None:
    """A missing file or a file that is not MCAP: exit 1, the error names the file."""
    missing = tmp_path / "missing.mcap"
    assert main(["log", action, str(missing)]) == 1
    err = capsys.readouterr().err
    assert str(missing) in err and "no such file" in err
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    assert main(["log", action, str(text)]) == 1
    assert "not an MCAP file" in capsys.readouterr().err


def test_json_logging_writes_one_json_object_per_line(capsys: pytest.CaptureFixture[str]) -> None:
    """json=True: every structlog event and stdlib record is a JSON line on stderr."""
    configure_logging(json=True, level="info")
    structlog.get_logger().info("armed", period_s=0.1)
    structlog.get_logger().debug("hidden")
    logging.getLogger("can").warning("bus %s", "error")
    lines = [json.loads(line) for line in capsys.readouterr().err.splitlines()]
    assert lines[0]["event"] == "armed" and lines[0]["period_s"] == 0.1
    assert lines[0]["level"] == "info" and lines[0]["timestamp"].endswith("Z")
    assert lines[1]["event"] == "bus error" and lines[1]["logger"] == "can"
    assert len(lines) == 2


def test_console_logging_is_readable_and_level_is_checked(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """json=False: a key=value console line; an unknown level is an error naming it."""
    configure_logging(json=False, level="debug")
    structlog.get_logger().debug("sample_late", lateness_us=812)
    err = capsys.readouterr().err
    assert "sample_late" in err and "lateness_us=812" in err
    with pytest.raises(ValueError, match="'verbose' is not one of"):
        configure_logging(level="verbose")
    configure_logging(json=True, level="warning")


def test_log_files_are_0640_and_new_directories_0750_whatever_the_umask(tmp_path: Path) -> None:
    old = os.umask(0)
    try:
        logger = RunLogger(tmp_path / "a" / "b", **tuple_logger(["cycle"]), metadata={})
        logger.log_sample(T0_NS, [1])
        logger.close()
        out = recover(logger.paths[0], tmp_path / "a" / "copy.mcap")
    finally:
        os.umask(old)
    assert stat.S_IMODE(logger.paths[0].stat().st_mode) == 0o640
    assert stat.S_IMODE(out.dst.stat().st_mode) == 0o640
    for d in (tmp_path / "a", tmp_path / "a" / "b"):
        assert stat.S_IMODE(d.stat().st_mode) == 0o750, d

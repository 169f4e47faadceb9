"""The report's rough edges from a new user's first hour: the error's sign, no bare "n/a",
a log with nothing to report, and a recovered copy beside its original (counted once)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import matplotlib.pyplot as plt
import pytest
from test_report import MRAC_FIELDS, PID_FIELDS, square_run, write

from hydrod.cli import main
from hydrod.logs import RunLogger, read_run, recover
from hydrod.logs.schemas import tuple_logger
from hydrod.report.figures import fig_error


def test_the_error_figure_says_e_is_x_minus_y(tmp_path: Path) -> None:
    """e_mm is x − y (model output minus measured); the legend said y − x."""
    run = read_run(write(tmp_path, square_run(50), MRAC_FIELDS))
    fig = fig_error(run)
    try:
        labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    finally:
        plt.close(fig)
    assert labels == ["e = x − y"]
    assert "e = x − y" in (fig_error.__doc__ or "")


def test_every_n_a_in_the_table_says_why(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A PID run with a constant reference: no steps, no lateness field: each n/a is followed
    by its reason, never a bare 'n/a mm'."""
    rows = square_run(60, half_period_s=100.0)  # one plateau, no step
    fields = [f for f in PID_FIELDS if f != "lateness_us"]
    path = write(tmp_path, rows, fields, config=None)
    assert main(["report", str(path), "--no-figures"]) == 0
    table = capsys.readouterr().out
    assert not re.search(r"n/a\s+(mm|µs|N)\b", table), table
    assert "n/a (the reference has no step)" in table
    assert "n/a (the log has no lateness_us field)" in table
    assert main(["report", str(path), "--no-figures", "--json"]) == 0
    why = json.loads(capsys.readouterr().out)["why_missing"]
    assert why["rms_error_motion_mm"] == "the reference has no step"


def test_a_log_without_samples_is_an_error_not_four_empty_figures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    logger = RunLogger(tmp_path / "log", **tuple_logger(["cycle", "y_mm"]), metadata={})
    logger.log_event(1, {"kind": "arm_refused", "reason": "board busy"})
    logger.close()
    assert main(["report", str(logger.paths[0]), "--out", str(tmp_path / "fig")]) == 1
    assert "no samples to report on (events: arm_refused)" in capsys.readouterr().err
    assert not (tmp_path / "fig").exists()


@pytest.mark.parametrize("name", [None, "kept-copy.mcap"], ids=["default name", "renamed"])
def test_a_recovered_copy_beside_its_original_counts_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str | None
) -> None:
    """`hydrod log recover` writes the copy beside the log; report, log info (and replay's
    expand_paths) on the directory read the copy in the original's place: 98 cycles of a
    49-cycle run was the bug."""
    path = write(tmp_path / "runs", square_run(200), MRAC_FIELDS)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 3 // 4])  # a crash
    crashed = read_run(path).n_samples
    args = ["log", "recover", str(path)] + (["-o", str(path.with_name(name))] if name else [])
    assert main(args) == 0
    capsys.readouterr()
    assert main(["report", str(path.parent), "--no-figures", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["cycles"] == crashed and not summary["truncated"]
    assert summary["replaced"] == [str(path)]
    assert main(["log", "info", str(path.parent), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["samples"] == crashed and len(info["files"]) == 1
    both = [path, *(p for p in path.parent.glob("*.mcap") if p != path)]
    assert read_run(both).n_samples == crashed  # named explicitly, both: still once
    recover(path, tmp_path / "elsewhere.mcap")  # a copy in another directory is its own file
    assert read_run([path, tmp_path / "elsewhere.mcap"]).n_samples == 2 * crashed

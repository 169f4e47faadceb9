"""Truncated logs replay what is there and say so; input that cannot be replayed is exit 2
with a message naming the file and the reason."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from replay_logs import rewrite, samples_of

from hydrod.cli import main
from hydrod.replay import replay


@pytest.fixture()
def rotated(rotated_run: list[Path]) -> list[Path]:
    return rotated_run


def run_cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(["replay", *args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_a_truncated_log_replays_what_is_there_and_says_so(
    rotated: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A crash mid-write (the file cut at 60 %, inside a chunk): the complete chunks before
    the cut replay exactly, exit 0, and the output says the log is truncated."""
    whole = rewrite(rotated, tmp_path / "whole.mcap", chunk_size=2048)
    data = whole.read_bytes()
    cut = tmp_path / "cut.mcap"
    # 60 % into the data section (the summary after it repeats the schemas: its size is not
    # the samples')
    summary_start = int.from_bytes(data[-8 - 29 + 9 : -8 - 29 + 17], "little")
    cut.write_bytes(data[: int(summary_start * 0.6)])
    code, out, _ = run_cli([str(cut)], capsys)
    assert code == 0
    assert "TRUNCATED" in out and "MATCH" in out
    res = replay(cut)
    total = len(samples_of(rotated))
    assert res.truncated and res.match
    assert 0 < res.cycles < total


def test_a_truncated_log_reports_in_json(
    rotated: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    whole = rewrite(rotated, tmp_path / "whole.mcap", chunk_size=2048)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[:-100])  # the footer and summary are gone
    code, out, _ = run_cli([str(cut), "--json"], capsys)
    doc = json.loads(out)
    assert code == 0 and doc["match"] is True and doc["truncated"] is True
    assert doc["files"][0]["stop_reason"]


def test_missing_file_is_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = run_cli([str(tmp_path / "nope.mcap")], capsys)
    assert code == 2 and "nope.mcap: no such file" in err


def test_a_file_that_is_not_mcap_is_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "run.mcap"
    path.write_text("cycle,y_mm\n0,100.0\n", encoding="utf-8")
    code, out, err = run_cli([str(path), "--json"], capsys)
    assert code == 2 and "not an MCAP file" in err
    assert json.loads(out)["error"].endswith("(bad magic b'cycle,y_')")


def test_a_log_without_config_metadata_is_exit_2(
    rotated: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bare = rewrite(
        rotated,
        tmp_path / "bare.mcap",
        metadata=lambda name, values: None if name == "config" else values,
    )
    code, _, err = run_cli([str(bare)], capsys)
    assert code == 2 and "no 'config' metadata record" in err


def test_an_unknown_controller_mode_is_exit_2(
    rotated: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def mode_x(name: str, values: dict[str, str]) -> dict[str, str]:
        if name == "config":
            cfg: dict[str, Any] = json.loads(values["json"])
            cfg["controller"]["mode"] = "fuzzy"
            values = {**values, "json": json.dumps(cfg)}
        return values

    bad = rewrite(rotated, tmp_path / "fuzzy.mcap", metadata=mode_x)
    code, _, err = run_cli([str(bad)], capsys)
    assert code == 2 and "controller.mode 'fuzzy': unknown controller mode" in err


def test_a_later_rotated_file_alone_is_exit_2(
    rotated: list[Path], capsys: pytest.CaptureFixture[str]
) -> None:
    """Its controller state depends on the earlier files: refuse rather than mismatch."""
    code, _, err = run_cli([str(rotated[1])], capsys)
    assert code == 2 and "continues a rotated run" in err


def test_rotated_files_out_of_order_are_exit_2(
    rotated: list[Path], capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = run_cli([str(rotated[0]), str(rotated[2]), str(rotated[1])], capsys)
    assert code == 2 and "not consecutive parts" in err


def test_a_missing_middle_file_is_exit_2(
    rotated: list[Path], capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = run_cli([str(rotated[0]), str(rotated[2])], capsys)
    assert code == 2 and "not consecutive parts" in err


def test_files_of_two_runs_are_exit_2(
    rotated: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def other_run(name: str, values: dict[str, str]) -> dict[str, str]:
        return {**values, "pid": "1"} if name == "run" else values

    other = rewrite(rotated[1:2], tmp_path / "other.mcap", metadata=other_run)
    code, _, err = run_cli([str(rotated[0]), str(other)], capsys)
    assert code == 2 and "not a file of the same run" in err

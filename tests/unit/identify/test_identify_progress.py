"""`hydrod identify` shows its progress: the total of experiments up front, each finished one
counted, the running one named, a tick per sample (so the ETA moves during a long one)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from ident_builders import LIMITS, areas_from_plant, table1_target

from hydrod.cli import main
from hydrod.identify import IdentOptions, identify
from hydrod.identify.runner import planned_experiments

ROOT = Path(__file__).resolve().parents[3]
BASE = ROOT / "configs" / "sim-table1-15kg.yaml"


class RecordingSink:
    def __init__(self) -> None:
        self.totals: list[float] = []
        self.done = 0.0
        self.details: list[str] = []
        self.ticks = 0
        self.done_at_detail: list[float] = []

    def set_total(self, total: float) -> None:
        self.totals.append(total)

    def update(self, done: float | None = None, detail: str | None = None) -> None:
        if done is not None:
            self.done = done
        if detail is not None:
            self.details.append(detail)
            self.done_at_detail.append(self.done)

    def advance(self, n: float = 1.0, detail: str | None = None) -> None:
        self.update(self.done + n, detail)

    def tick(self) -> None:
        self.ticks += 1


def test_every_planned_experiment_is_counted_once_and_the_count_ends_at_the_total() -> None:
    opt = IdentOptions(velocity_repeats=2)
    target = table1_target("15kg")
    sink = RecordingSink()
    result = identify(target, LIMITS, areas_from_plant(target.plant), opt, progress=sink)
    total = planned_experiments(opt)
    assert sink.totals == [total] == [2 + 1 + 9 + 2 * 2 * 2 + 1]
    assert sink.done == total
    assert sink.ticks == result.samples  # one per sample, start included
    assert sink.details[0].startswith("coarse break-away")
    assert sink.details[2].startswith("relay + PRBS excitation")
    assert sum(d.startswith("constant velocity") for d in sink.details) >= 2 * 2 * 2
    assert sink.details[-1].startswith("moving back to")
    # A phase is named before it is counted: the count only grows between the names.
    assert sink.done_at_detail == sorted(sink.done_at_detail)
    assert sink.done_at_detail[-1] == total - 1


def test_the_cli_logs_progress_with_the_total_off_a_tty(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Off a tty (pytest's capture), the progress is structlog JSON on stderr, ending in a
    `progress_done` record with done = total; stdout keeps only what was asked for."""
    out = tmp_path / "fragment.yaml"
    code = main(
        [
            "identify",
            "--config",
            str(BASE),
            "--in-process",
            "--out",
            str(out),
            "--velocity-repeats",
            "2",
        ]
    )
    assert code == 0
    captured = capsys.readouterr()
    records = [json.loads(line) for line in captured.err.splitlines() if line.startswith("{")]
    done = [r for r in records if r.get("event") == "progress_done"]
    assert len(done) == 1
    total = planned_experiments(IdentOptions(velocity_repeats=2))
    assert done[0]["done"] == done[0]["total"] == total
    assert done[0]["unit"] == "experiments" and done[0]["detail"] == "done"
    assert captured.out == ""

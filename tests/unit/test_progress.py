"""hydrod.progress: the pure formatting, and when the live line or the log record shows."""

from __future__ import annotations

import io
from typing import Any

import pytest

from hydrod.progress import (
    LOG_INTERVAL_S,
    TTY_INTERVAL_S,
    Progress,
    ProgressSnapshot,
    format_duration,
    format_progress,
    progress_fields,
)


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


class RecordingLog:
    def __init__(self) -> None:
        self.records: list[tuple[str, dict[str, Any]]] = []

    def info(self, event: str, **kw: Any) -> None:
        self.records.append((event, kw))


class TtyStream(io.StringIO):
    def isatty(self) -> bool:
        return True


# -- pure -------------------------------------------------------------------------------------


def test_eta_is_the_mean_rate_so_far() -> None:
    """12 of 60 done in 30 s: 2.5 s each, 48 left, so 120 s."""
    snap = ProgressSnapshot("identify", done=12, total=60, elapsed_s=30.0)
    assert snap.fraction == pytest.approx(0.2)
    assert snap.eta_s == pytest.approx(120.0)


def test_no_eta_before_anything_is_done_and_none_left_after_the_total() -> None:
    assert ProgressSnapshot("x", done=0, total=10, elapsed_s=5.0).eta_s is None
    over = ProgressSnapshot("x", done=12, total=10, elapsed_s=5.0)
    assert over.eta_s == 0.0 and over.fraction == 1.0
    assert ProgressSnapshot("x", done=3, total=0, elapsed_s=1.0).fraction == 0.0


@pytest.mark.parametrize(
    ("seconds", "text"),
    [
        (None, "?"),
        (float("nan"), "?"),
        (0.44, "0.4 s"),
        (9.96, "10 s"),
        (42.4, "42 s"),
        (59.6, "1 min 00 s"),
        (245, "4 min 05 s"),
        (4020, "1 h 07 min"),
        (-3, "0.0 s"),
    ],
)
def test_durations_read_as_a_person_says_them(seconds: float | None, text: str) -> None:
    assert format_duration(seconds) == text


def test_the_line_has_the_count_the_total_the_percent_the_elapsed_time_and_the_eta() -> None:
    snap = ProgressSnapshot(
        "hydrod identify",
        done=12,
        total=61,
        unit="experiments",
        elapsed_s=90.0,
        detail="constant velocity +20.0 mm/s",
    )
    assert format_progress(snap) == (
        "hydrod identify: 12/61 experiments (20 %), 1 min 30 s elapsed, ETA 6 min 08 s: "
        "constant velocity +20.0 mm/s"
    )
    assert format_progress(snap, final=True) == (
        "hydrod identify: 12/61 experiments (20 %) in 1 min 30 s: constant velocity +20.0 mm/s"
    )
    assert format_progress(ProgressSnapshot("run", done=12.5, total=80.0, elapsed_s=3.0)) == (
        "run: 12.5/80 (16 %), 3.0 s elapsed, ETA 16 s"
    )


def test_the_record_has_the_same_numbers_as_fields() -> None:
    snap = ProgressSnapshot(
        "bench", done=1, total=4, unit="modes", elapsed_s=2.04, detail="MRAC both"
    )
    assert progress_fields(snap) == {
        "label": "bench",
        "done": 1,
        "total": 4,
        "unit": "modes",
        "percent": 25.0,
        "elapsed_s": 2.0,
        "eta_s": 6.1,
        "detail": "MRAC both",
    }
    assert progress_fields(ProgressSnapshot("b", 0, 4))["eta_s"] is None


# -- when it shows ----------------------------------------------------------------------------


def test_off_a_tty_a_record_every_log_interval_and_one_at_the_end() -> None:
    """Calls every 0.1 s for 25 s: records at 10 s and 20 s (not per call), then the final."""
    clock, log = FakeClock(), RecordingLog()
    p = Progress(250, label="run", unit="cycles", stream=io.StringIO(), log=log, clock=clock)
    assert not p.live
    for _ in range(250):
        clock.t += 0.1
        p.advance()
    assert [e for e, _ in log.records] == ["progress", "progress"]
    assert [kw["elapsed_s"] for _, kw in log.records] == pytest.approx(
        [LOG_INTERVAL_S, 2 * LOG_INTERVAL_S], abs=0.11
    )
    first = log.records[0][1]
    assert first["done"] == pytest.approx(100, abs=1) and first["total"] == 250
    assert first["eta_s"] == pytest.approx(15.0, abs=0.2)
    p.finish(detail="done")
    p.finish()  # once only
    assert [e for e, _ in log.records] == ["progress", "progress", "progress_done"]
    assert log.records[-1][1]["done"] == 250 and log.records[-1][1]["detail"] == "done"


def test_tick_shows_a_changed_detail_once_the_interval_has_passed() -> None:
    """Updates at phase boundaries only: a tick between them shows the running phase."""
    clock, log = FakeClock(), RecordingLog()
    p = Progress(3, label="identify", log=log, stream=io.StringIO(), clock=clock)
    p.update(detail="excitation")
    assert log.records == []  # too soon after the start
    clock.t += LOG_INTERVAL_S
    p.tick()
    assert log.records[-1][1]["detail"] == "excitation"
    p.tick()
    assert len(log.records) == 1  # nothing new is due


def test_on_a_tty_one_line_rewritten_in_place_at_most_twice_a_second() -> None:
    clock, log = FakeClock(), RecordingLog()
    stream = TtyStream()
    p = Progress(10, label="identify", unit="experiments", stream=stream, log=log, clock=clock)
    assert p.live
    for _ in range(8):
        clock.t += 0.125  # eight updates in one second
        p.advance(detail="step")
    p.finish()
    out = stream.getvalue()
    frames = out.split("\r\x1b[2K")[1:]
    assert len(frames) == 3  # at 0.5 s and 1.0 s, then the final line
    assert frames[0] == "identify: 4/10 experiments (40 %), 0.5 s elapsed, ETA 0.8 s: step"
    assert frames[-1] == "identify: 8/10 experiments (80 %) in 1.0 s: step\n"
    assert out.count("\n") == 1 and log.records == []  # the tty line is not logged as well
    assert TTY_INTERVAL_S == 0.5


def test_a_context_manager_finishes_even_when_the_task_raises() -> None:
    clock, log = FakeClock(), RecordingLog()
    with (
        pytest.raises(RuntimeError),
        Progress(5, label="t", log=log, stream=io.StringIO(), clock=clock) as p,
    ):
        p.advance()
        raise RuntimeError("boom")
    assert [e for e, _ in log.records] == ["progress_done"]
    assert log.records[0][1]["done"] == 1


def test_set_total_rescales_the_percent_and_eta() -> None:
    clock, log = FakeClock(), RecordingLog()
    p = Progress(10, label="t", log=log, stream=io.StringIO(), clock=clock)
    clock.t += 4.0
    p.advance(2)
    p.set_total(4)
    snap = p.snapshot()
    assert snap.fraction == pytest.approx(0.5) and snap.eta_s == pytest.approx(4.0)

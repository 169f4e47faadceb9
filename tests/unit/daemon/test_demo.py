"""`hydrod demo`'s summary says what the loop said: cycles, SAMPLEs received, missed, skipped."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import pytest

from hydrod.commands.demo import (
    DEMO_CONFIG,
    DEMO_SAMPLE_TIMEOUT_FRACTION,
    demo_config,
    summarize,
)
from hydrod.config import SafetyConfig, parse_config
from hydrod.daemon import run_daemon
from hydrod.logs import RunLogger
from hydrod.logs.schemas import tuple_logger
from hydrod.safety import FaultReason


def test_summary_counts_are_the_loops_cycles_samples_and_missed(tmp_path: Path) -> None:
    """A short demo-like run with one dropped reply: the summary's cycles, samples and missed
    are the loop's own (its finished line): one cycle without a SAMPLE is a missed cycle, not
    a sample, so samples = cycles - missed - skipped."""
    data = copy.deepcopy(DEMO_CONFIG)
    data["duration_s"] = 4.0
    data["link"]["board"]["faults"] = [{"after_syncs": 10, "fault": {"kind": "drop_replies",
                                                                       "count": 1}}]
    data["logging"] = {"directory": str(tmp_path), "status_line": False}
    outcome = run_daemon(parse_config(data, "test"), configure_logs=False)
    assert outcome.exit_code == 0 and outcome.result is not None
    res = outcome.result
    assert res.missed >= 1 and res.samples == res.cycles - res.missed - res.skipped
    text = summarize(outcome.log_paths)
    match = re.search(r"cycles: (\d+)\s+samples: (\d+)\s+missed: (\d+)\s+skipped: (\d+)", text)
    assert match is not None, text
    assert tuple(int(g) for g in match.groups()) == (res.cycles, res.samples, res.missed,
                                                     res.skipped)


def _demo_like(tmp_path: Path, duration_s: float, faults: list[dict[str, object]],
               sample_timeout_s: float | None = None) -> dict[str, object]:
    data = copy.deepcopy(DEMO_CONFIG)
    data["duration_s"] = duration_s
    data["link"]["board"]["faults"] = faults
    if sample_timeout_s is None:
        del data["link"]["sample_timeout_s"]  # the real-time default: min(period/2, 50 ms)
    data["logging"] = {"directory": str(tmp_path), "status_line": False}
    return data


def test_demo_waits_most_of_its_lockstep_period_for_a_sample() -> None:
    """The demo is lockstep (the plant waits for each SYNC), so it waits for a SAMPLE 90 % of
    its wall-clock loop period, not the real-time default of half of it; the safety budget is
    unchanged, and 80 s of plant time at 4x leave room for start-up within 30 s of wall time."""
    cfg = demo_config(Path("unused"))
    assert cfg.link.kind == "sim" and cfg.link.board.timing == "lockstep"
    assert cfg.sample_timeout_s == pytest.approx(DEMO_SAMPLE_TIMEOUT_FRACTION * cfg.loop_period_s)
    assert cfg.sample_timeout_s > min(cfg.loop_period_s / 2, 0.05)
    assert cfg.safety.missed_sample_budget == SafetyConfig().missed_sample_budget
    assert cfg.duration_s is not None and cfg.duration_s / cfg.time_scale <= 20.0
    realtime = copy.deepcopy(DEMO_CONFIG)
    del realtime["link"]["sample_timeout_s"], realtime["time_scale"]
    realtime["link"]["board"]["timing"] = "realtime"
    assert parse_config(realtime, "test").sample_timeout_s == 0.05  # defaults kept for rigs


def test_demo_rides_through_replies_late_by_more_than_half_its_period(tmp_path: Path) -> None:
    """Three SAMPLEs in a row 15 ms late (as a board process descheduled on a busy PC sends
    them) at the demo's 25 ms loop period: with the demo's sample timeout (22.5 ms) nothing is
    missed; with the real-time default (12.5 ms) the same run faults MISSED_SAMPLES."""
    late = [{"after_syncs": 10, "fault": {"kind": "delay_replies", "count": 3, "delay_ms": 15}}]
    demo = run_daemon(parse_config(_demo_like(tmp_path / "demo", 4.0, late,
                                              sample_timeout_s=demo_config(tmp_path)
                                              .sample_timeout_s), "test"),
                      configure_logs=False)
    assert demo.exit_code == 0 and demo.result is not None
    assert demo.result.missed == 0 and demo.result.fault is None
    default = run_daemon(parse_config(_demo_like(tmp_path / "default", 4.0, late), "test"),
                         configure_logs=False)
    assert default.exit_code == 1 and default.result is not None
    assert default.result.fault is not None
    assert default.result.fault.reason == FaultReason.MISSED_SAMPLES


def test_summary_of_a_run_that_faulted_before_any_controlled_cycle(tmp_path: Path) -> None:
    """A log with no finite error (a fault at cycle 0) is summarized, not a crash: it says no
    controlled cycle was logged and names the fault."""
    fields = ["cycle", "y_mm", "r_mm", "e_mm", "f_s_pos_volts", "f_s_neg_volts",
              "f_c_pos_volts", "f_c_neg_volts", "lateness_us", "sync_to_cmd_us", "missed"]
    logger = RunLogger(tmp_path, **tuple_logger(fields),
                       metadata={"config": {"json": json.dumps({"period_s": 0.1})}})
    nan = float("nan")
    logger.log_sample(1_765_000_000_000_000_000, [0, 100.0, nan, nan, nan, nan, nan, nan,
                                                  90.0, nan, 0])
    logger.log_event(1_765_000_000_000_000_000, {"kind": "fault", "cycle": 0, "code": 4,
                                                 "reason": "BOARD_FAULT"})
    logger.close()
    text = summarize(logger.paths)
    assert "no controlled cycle was logged" in text
    assert "faults: BOARD_FAULT" in text

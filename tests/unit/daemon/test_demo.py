"""`hydrod demo`: its summary says what the loop said (cycles, SAMPLEs received, missed,
skipped) and what ran (the mode, in fitting words), it keeps its log and names the next command,
and its PID is the tuned baseline of the Fig. 10 bench."""

from __future__ import annotations

import copy
import dataclasses
import json
import re
import shlex
from pathlib import Path

import pytest

from hydrod.cli import main as cli_main
from hydrod.commands.demo import (
    DEMO_CONFIG,
    DEMO_LOG_DIR,
    DEMO_MASSES,
    DEMO_SAMPLE_TIMEOUT_FRACTION,
    PID_TUNE_DURATION_S,
    demo_config,
    demo_pid_gains,
    summarize,
)
from hydrod.config import LoggingConfig, SafetyConfig, parse_config
from hydrod.control.params import PidGains
from hydrod.daemon import run_daemon
from hydrod.logs import RunLogger
from hydrod.logs.schemas import tuple_logger
from hydrod.paper.fig10 import tune_pid
from hydrod.safety import FaultReason


def test_summary_counts_are_the_loops_cycles_samples_and_missed(tmp_path: Path) -> None:
    """A short demo-like run with one dropped reply: the summary's cycles, samples and missed
    are the loop's own (its finished line): one cycle without a SAMPLE is a missed cycle, not
    a sample, so samples = cycles - missed - skipped."""
    data = copy.deepcopy(DEMO_CONFIG)
    data["duration_s"] = 4.0
    data["link"]["board"]["faults"] = [
        {"after_syncs": 10, "fault": {"kind": "drop_replies", "count": 1}}
    ]
    data["logging"] = {"directory": str(tmp_path), "status_line": False}
    outcome = run_daemon(parse_config(data, "test"), configure_logs=False)
    assert outcome.exit_code == 0 and outcome.result is not None
    res = outcome.result
    assert res.missed >= 1 and res.samples == res.cycles - res.missed - res.skipped
    text = summarize(outcome.log_paths)
    match = re.search(r"cycles: (\d+)\s+samples: (\d+)\s+missed: (\d+)\s+skipped: (\d+)", text)
    assert match is not None, text
    assert tuple(int(g) for g in match.groups()) == (
        res.cycles,
        res.samples,
        res.missed,
        res.skipped,
    )


def _demo_like(
    tmp_path: Path,
    duration_s: float,
    faults: list[dict[str, object]],
    sample_timeout_s: float | None = None,
) -> dict[str, object]:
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
    demo = run_daemon(
        parse_config(
            _demo_like(
                tmp_path / "demo",
                4.0,
                late,
                sample_timeout_s=demo_config(tmp_path).sample_timeout_s,
            ),
            "test",
        ),
        configure_logs=False,
    )
    assert demo.exit_code == 0 and demo.result is not None
    assert demo.result.missed == 0 and demo.result.fault is None
    default = run_daemon(
        parse_config(_demo_like(tmp_path / "default", 4.0, late), "test"), configure_logs=False
    )
    assert default.exit_code == 1 and default.result is not None
    assert default.result.fault is not None
    assert default.result.fault.reason == FaultReason.MISSED_SAMPLES


def test_summary_of_a_run_that_faulted_before_any_controlled_cycle(tmp_path: Path) -> None:
    """A log with no finite error (a fault at cycle 0) is summarized, not a crash: it says no
    controlled cycle was logged and names the fault."""
    fields = [
        "cycle",
        "y_mm",
        "r_mm",
        "e_mm",
        "f_s_pos_volts",
        "f_s_neg_volts",
        "f_c_pos_volts",
        "f_c_neg_volts",
        "lateness_us",
        "sync_to_cmd_us",
        "missed",
    ]
    logger = RunLogger(
        tmp_path,
        **tuple_logger(fields),
        metadata={"config": {"json": json.dumps({"period_s": 0.1})}},
    )
    nan = float("nan")
    logger.log_sample(
        1_765_000_000_000_000_000, [0, 100.0, nan, nan, nan, nan, nan, nan, 90.0, nan, 0]
    )
    logger.log_event(
        1_765_000_000_000_000_000, {"kind": "fault", "cycle": 0, "code": 4, "reason": "BOARD_FAULT"}
    )
    logger.close()
    text = summarize(logger.paths)
    assert "no controlled cycle was logged" in text
    assert "faults: BOARD_FAULT" in text


def _summary_rms_mm(text: str) -> float:
    match = re.search(r"tracking error e = x - y: RMS ([0-9.]+) mm", text)
    assert match is not None, text
    return float(match.group(1))


def test_demo_keeps_its_log_and_ends_with_the_command_that_reads_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Without --log-dir the log goes to runs/ in the working directory (the daemon's
    default `logging.directory`) and stays there; the summary's last line is `hydrod report`
    on that very file, and that command then works."""
    monkeypatch.chdir(tmp_path)
    assert DEMO_LOG_DIR == LoggingConfig().directory == Path("runs")
    assert cli_main(["demo", "--duration", "2"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    logs = sorted((tmp_path / "runs").glob("demo-*.mcap"))
    assert len(logs) == 1
    assert out[-1].startswith("next: hydrod report ")
    args = shlex.split(out[-1].removeprefix("next: ").split("  (")[0])
    assert [Path(a).resolve() for a in args[2:]] == logs
    assert cli_main(["report", "--no-figures", *args[2:]]) == 0
    assert "RMS error" in capsys.readouterr().out


def test_demo_log_dir_wins_and_an_unusable_one_is_a_clear_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    assert cli_main(["demo", "--duration", "1", "--log-dir", "mine"]) == 0
    assert len(list((tmp_path / "mine").glob("demo-*.mcap"))) == 1
    assert not (tmp_path / "runs").exists()
    capsys.readouterr()
    (tmp_path / "a-file").write_text("x")
    assert cli_main(["demo", "--log-dir", "a-file/logs"]) == 2
    err = capsys.readouterr().err
    assert "a-file/logs" in err and "--log-dir" in err and "Traceback" not in err


def test_demo_pid_gains_are_what_the_fig10_bench_tunes_for_each_mass() -> None:
    """The stored gains are the bench's Nelder–Mead result (re-tuned here: ~2 s per mass),
    and `--mode pid` runs with them, not with the config's untuned defaults."""
    for mass in DEMO_MASSES:
        gains, _cost, _evaluations = tune_pid(mass, PID_TUNE_DURATION_S)
        stored = demo_pid_gains(mass)
        assert stored == pytest.approx(dataclasses.asdict(gains), rel=1e-9), (
            f"{mass}: the bench tunes other gains now: run `python bench/demo_pid_gains.py --write`"
        )
        cfg = demo_config(Path("unused"), "pid", mass)
        assert dataclasses.asdict(cfg.controller.pid) == stored
        assert cfg.controller.pid != PidGains()


def test_demo_pid_is_a_fair_baseline_and_says_it_does_not_adapt(tmp_path: Path) -> None:
    """20 s of `--mode pid` on the 15 kg plant: the tuned PID tracks to ~0.24 mm RMS (the
    untuned defaults gave 2.97 mm), and the summary describes a fixed-gain PID, not adapting
    estimates."""
    cfg = demo_config(tmp_path, "pid", "15kg", duration_s=20.0)
    data = cfg.model_dump(mode="json")
    data["logging"]["status_line"] = False
    outcome = run_daemon(parse_config(data, "test"), configure_logs=False)
    assert outcome.exit_code == 0
    text = summarize(outcome.log_paths)
    assert _summary_rms_mm(text) < 0.35
    assert "PID baseline, gains tuned for this plant" in text
    assert "fixed gains: nothing adapts" in text
    assert "adapt as" not in text and "as the estimates adapt" not in text
    assert "compare: hydrod demo --mode both" in text


def test_demo_mrac_summary_names_the_initial_error_and_the_measured_trend(tmp_path: Path) -> None:
    """The MRAC demo sets the paper's 40 % initial error itself (whatever the config default)
    and the summary says so; the per-half-period heading states the trend it measured."""
    assert DEMO_CONFIG["controller"]["initial_relative_error"] == 0.4
    cfg = demo_config(tmp_path, "both", "15kg", duration_s=40.0)
    assert cfg.controller.initial_relative_error == 0.4
    data = cfg.model_dump(mode="json")
    data["logging"]["status_line"] = False
    outcome = run_daemon(parse_config(data, "test"), configure_logs=False)
    assert outcome.exit_code == 0
    text = summarize(outcome.log_paths)
    assert (
        "controller: MRAC with static and Coulomb friction compensation, estimates started 40 % off"
    ) in text
    match = re.search(
        r"the RMS error falls from ([0-9.]+) to ([0-9.]+) mm as the estimates "
        r"adapt",
        text,
    )
    assert match is not None, text
    assert float(match.group(2)) < 0.8 * float(match.group(1))
    assert "(plant: 1.000, 0.600, 0.500, 0.300 V)" in text

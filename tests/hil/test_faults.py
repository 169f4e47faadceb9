"""HIL fault scenarios: the virtual board (`hydrod sim`) and the daemon (`hydrod run`) as two
processes on a python-can udp_multicast bus, with faults injected through the board's control
channel (or by killing a process), judged only by what the processes emit.

Every fault must end the same way, as a rig needs it to:

* the valve is null: the last VALVE_CMD in the MCAP log has dac_counts 0, the last VALVE_CMD
  on the bus (recorded here by a third python-can node) is 0 and the board reports itself
  disarmed at 0 V (its control-channel `status` and its structlog `state_changed` lines);
* the reason is latched and named: the first `fault` event on the MCAP event channel, the
  `fault_code` of the last sample and the daemon's structlog `fault` / `finished` lines;
* the log is readable up to the fault: cycle indices contiguous from 0, the fault in it.

The plant is the paper's table1 15 kg model in real time (configs/sim-udp-table1-15kg.yaml,
y0 = 100 mm, square wave of 20 mm); each run lasts a few seconds.

Isolation: every config has its own ff11:: group *and* UDP port (harness.new_udp_port: a
group alone does not isolate python-can udp_multicast buses on one host); the bus recorder
joins the same pair.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bus_recorder import BusRecorder
from harness import Proc, Rig, load_yaml, rig_at
from mcap.reader import make_reader

from firmware_protocol import (
    HOST_MESSAGES,
    PROTOCOL_VERSION,
    Command,
    CommandMsg,
    FaultCode,
    Hello,
    Sync,
    ValveCmd,
)
from hydrod.daemon import EXIT_BOARD, EXIT_FAULT, EXIT_OK
from hydrod.logs.read import RunData, read_run
from hydrod.safety import FaultReason

#: The base config's board: command watchdog (sim default) and sample period.
COMMAND_TIMEOUT_MS = 300
PERIOD_S = 0.1
#: How long a step waits for a process to reach a state before the test fails (not a
#: performance bound: generous for a loaded 2-core machine).
WAIT_S = 30.0


# ---- configs and runs -----------------------------------------------------------------------


def udp_config(rig: Rig, overrides: Mapping[str, Any] | None = None) -> tuple[Path, str, int]:
    """A harness config (own ff11:: group and UDP port); returns (path, group, port)."""
    path = rig.config(overrides)
    data = load_yaml(path)
    group, port = data["link"]["channel"], data["link"]["bus_kwargs"]["port"]
    # Both ends and the recorder must share group and port, or the test proves nothing.
    assert (group, port) == (rig.group, rig.udp_port)
    assert data["sim"]["transport"]["channel"] == group
    assert data["sim"]["transport"]["bus_kwargs"]["port"] == port
    return path, str(group), int(port)


@dataclass
class Scenario:
    """One board + one daemon run on a recorded bus."""

    rig: Rig
    config: Path
    bus: BusRecorder
    board: Proc
    daemon: Proc | None = None
    exit_code: int | None = None

    def status(self) -> dict[str, Any]:
        return self.rig.status()

    def wait_board(self, pred: Callable[[dict[str, Any]], bool], what: str) -> dict[str, Any]:
        """Poll the board's control channel until `pred(status)`; fail after WAIT_S."""
        deadline = time.monotonic() + WAIT_S
        status = self.status()
        while not pred(status):
            if time.monotonic() > deadline:
                raise AssertionError(f"board never reached: {what}; last status {status}")
            time.sleep(0.02)
            status = self.status()
        return status

    def wait_commanded(self, cycles: int) -> dict[str, Any]:
        """Wait until the board has taken `cycles` valid VALVE_CMDs (the loop is running)."""
        return self.wait_board(lambda s: s["valid_cmds"] >= cycles, f"{cycles} valid VALVE_CMDs")

    def start_daemon(self, duration_s: float | None) -> Proc:
        self.daemon = self.rig.start_daemon(self.config, duration_s)
        self.daemon.wait_for("armed", timeout_s=WAIT_S * 2)
        return self.daemon

    def wait_exit(self, slack_s: float = 40.0) -> int:
        assert self.daemon is not None
        self.exit_code = self.daemon.wait(slack_s + 10.0)
        return self.exit_code

    def log(self) -> RunData:
        return read_run(self.rig.log_paths())


@contextlib.contextmanager
def scenario(rig: Rig, overrides: Mapping[str, Any] | None = None) -> Iterator[Scenario]:
    """Write the config, start the bus recorder and the board (waits for board_ready)."""
    path, group, port = udp_config(rig, overrides)
    bus = BusRecorder(group, port)
    try:
        board = rig.start_board(path)
        yield Scenario(rig, path, bus, board)
    finally:
        bus.close()


@contextlib.contextmanager
def run_fault(
    rig: Rig,
    fault: Mapping[str, Any] | None,
    *,
    duration_s: float = 3.0,
    after_cycles: int = 10,
    overrides: Mapping[str, Any] | None = None,
) -> Iterator[Scenario]:
    """Board + daemon (`--duration duration_s`); `fault` injected through the control channel
    once the loop has sent `after_cycles` valid commands; yields after the daemon exited."""
    with scenario(rig, overrides) as sc:
        sc.start_daemon(duration_s)
        sc.wait_commanded(after_cycles)
        if fault is not None:
            rig.fault(dict(fault))
        sc.wait_exit()
        yield sc


# ---- shared verdicts ------------------------------------------------------------------------


def contiguous_cycles(run: RunData) -> np.ndarray:
    cycle = run.samples["cycle"]
    assert np.array_equal(cycle, np.arange(run.n_samples)), "cycle index has a gap"
    return cycle


def first_fault_index(run: RunData) -> int:
    code = run.field("fault_code")
    assert code is not None
    (idx,) = np.nonzero(code)
    assert idx.size, "no sample carries a fault code"
    return int(idx[0])


def fault_detail(sc: Scenario) -> str:
    """The `detail` of the daemon's first structlog `fault` line."""
    assert sc.daemon is not None
    faults = sc.daemon.named("fault")
    assert faults, sc.daemon.tail()
    return str(faults[0]["detail"])


def assert_board_disarmed_at_null(
    sc: Scenario, *, states: tuple[str, ...] = ("IDLE", "FAULT", "BOOT")
) -> None:
    """The board itself says: not ARMED, 0 V at the valve (control channel and structlog)."""
    status = sc.status()
    assert status["state"] in states, status
    assert status["valve_volts"] == 0.0, status
    changes = sc.board.named("state_changed")
    assert any(c["was"] == "ARMED" for c in changes), changes
    last = changes[-1]
    assert last["state"] != "ARMED" and last["valve_volts"] == 0.0, last


def assert_bus_ends_null(sc: Scenario) -> None:
    """The last VALVE_CMD on the wire is 0 counts, and the host disarmed after its last
    non-zero command."""
    cmds = sc.bus.valve_cmds()
    assert cmds, "no VALVE_CMD on the bus"
    assert cmds[-1].dac_counts == 0, cmds[-5:]
    assert any(c.dac_counts != 0 for c in cmds), "the valve was never driven: a vacuous run"
    heard = sc.bus.heard
    last_driven = max(
        i for i, h in enumerate(heard) if isinstance(h.msg, ValveCmd) and h.msg.dac_counts != 0
    )
    assert any(
        isinstance(h.msg, CommandMsg) and h.msg.command == Command.DISARM
        for h in heard[last_driven:]
    ), "no DISARM after the last driven command"


def assert_stopped_on(
    sc: Scenario, reason: FaultReason, board_code: FaultCode | None = None
) -> RunData:
    """Exit 1 with `reason` latched and logged everywhere, valve null everywhere."""
    daemon = sc.daemon
    assert daemon is not None
    assert sc.exit_code == EXIT_FAULT, daemon.tail()
    # structlog
    faults = daemon.named("fault")
    assert faults, daemon.tail()
    assert faults[0]["reason"] == reason.name and faults[0]["code"] == int(reason), faults[0]
    if board_code is not None:
        assert faults[0]["board_code"] == board_code.name, faults[0]
    finished = daemon.named("finished")[-1]
    assert finished["exit_code"] == EXIT_FAULT and finished["fault"] == reason.name, finished
    assert reason.name in finished["reason"], finished
    # MCAP: complete (the daemon closed it), readable up to the fault, reason latched
    run = sc.log()
    assert not run.truncated, run.files
    contiguous_cycles(run)
    events = [e for e in run.events if e["kind"] == "fault"]
    assert events and events[0]["reason"] == reason.name, run.events
    assert events[0]["code"] == int(reason), events[0]
    if board_code is not None:
        assert events[0]["board_code"] == board_code.name, events[0]
    code = run.field("fault_code")
    dac = run.field("dac_counts")
    assert code is not None and dac is not None
    k = first_fault_index(run)
    assert k >= 5, f"the fault came at cycle {k}: the run before it is missing"
    assert np.all(code[k:] == int(reason))
    assert np.all(dac[k:] == 0), dac[k:]
    assert dac[-1] == 0
    assert np.any(dac[:k] != 0), "the valve was never driven before the fault"
    safe = [e for e in run.events if e["kind"] == "safe_stop"]
    assert safe, run.events
    # the bus
    assert_bus_ends_null(sc)
    return run


def assert_clean_duration(sc: Scenario) -> RunData:
    """Exit 0 at the end of --duration, no fault anywhere, valve nulled by the safe stop."""
    daemon = sc.daemon
    assert daemon is not None
    assert sc.exit_code == EXIT_OK, daemon.tail()
    assert not daemon.named("fault"), daemon.named("fault")
    finished = daemon.named("finished")[-1]
    assert finished["reason"] == "duration" and finished["fault"] is None, finished
    run = sc.log()
    assert not run.truncated
    contiguous_cycles(run)
    code = run.field("fault_code")
    assert code is not None and not np.any(code)
    assert_bus_ends_null(sc)
    assert_board_disarmed_at_null(sc, states=("IDLE",))
    return run


# ---- process deaths and signals -------------------------------------------------------------


def test_board_killed_mid_run_the_daemon_nulls_and_stops_with_the_reason(rig: Rig) -> None:
    """SIGKILL of the board process mid-run. On CAN a dead node is silence (no transport error
    reaches the host), so the daemon sees consecutive missing SAMPLEs: MISSED_SAMPLES after the
    budget (3), null command on the bus, exit 1 (default policy: stop) with the reason."""
    with scenario(rig) as sc:
        sc.start_daemon(duration_s=20.0)
        sc.wait_commanded(10)
        sc.board.kill()
        assert sc.board.returncode == -signal.SIGKILL
        sc.wait_exit()
        run = assert_stopped_on(sc, FaultReason.MISSED_SAMPLES)
    missed = run.field("missed")
    assert missed is not None
    k = first_fault_index(run)
    # The last cycles are the budget's missed ones, nothing after the fault cycle is "sampled".
    assert np.all(missed[k - 2 : k + 1] == 1) and missed.sum() == 3, missed[-6:]
    assert "3 consecutive samples missed" in fault_detail(sc)


@dataclass
class LinkLostRun:
    daemon: Proc
    run: RunData


@pytest.fixture(scope="module")
def link_lost_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LinkLostRun]:
    """`hydrod run` with `link: {kind: sim, transport: serial}` (it starts the board itself on a
    pty), and SIGKILL of that board process mid-run; run once, judged by two specs."""
    with rig_at(tmp_path_factory.mktemp("link-lost")) as rig:
        sock = str(rig.sockdir / "sim-serial.sock")
        cfg = {
            "link": {
                "kind": "sim",
                "transport": "serial",
                "board": {
                    "plant": {"name": "table1", "mass": "15kg"},
                    "y0_mm": 100.0,
                    "control_socket": sock,
                },
            },
            "period_s": PERIOD_S,
            "reference": {"kind": "square", "amplitude_mm": 20.0, "period_s": 20.0},
            "logging": {"json_logs": True, "status_line": False},
        }
        daemon = rig.start_daemon(rig.raw_config(cfg, name="sim-serial.yaml"), duration_s=20.0)
        ident = daemon.wait_for("board_identified", timeout_s=WAIT_S * 2)
        match = re.search(r"board pid (\d+)", ident["driver"])
        assert match, ident
        daemon.wait_for("armed", timeout_s=WAIT_S)
        deadline = time.monotonic() + WAIT_S
        while rig.status(sock)["valid_cmds"] < 10:
            assert time.monotonic() < deadline, "the loop never ran"
            time.sleep(0.02)
        os.kill(int(match.group(1)), signal.SIGKILL)
        daemon.wait(60)
        yield LinkLostRun(daemon, read_run(rig.log_paths()))


def test_board_killed_under_a_sim_serial_link_is_link_lost(link_lost_run: LinkLostRun) -> None:
    """SIGKILL of the board behind a pty closes the far end: the daemon sees the transport
    fail (LINK_LOST, not a mere missed sample), stops with exit 1 (default: no re-arm) naming
    the reason, and its log is complete and readable up to the loss."""
    daemon, run = link_lost_run.daemon, link_lost_run.run
    assert daemon.returncode == EXIT_FAULT, daemon.tail()
    faults = daemon.named("fault")
    assert faults and faults[0]["reason"] == "LINK_LOST", daemon.tail()
    assert daemon.named("finished")[-1]["fault"] == "LINK_LOST"
    assert not run.truncated
    contiguous_cycles(run)
    assert run.n_samples >= 10
    events = [e for e in run.events if e["kind"] == "fault"]
    assert events and events[0]["reason"] == "LINK_LOST", run.events
    assert any(e["kind"] == "safe_stop" for e in run.events)


def test_the_cycle_that_lost_the_link_is_logged_with_the_valve_null(
    link_lost_run: LinkLostRun,
) -> None:
    """Every fault is in the sample channel too: the cycle in which the link died is logged
    with fault_code LINK_LOST and the command the daemon then holds, null (as for every other
    fault, the last VALVE_CMD of the log is 0)."""
    run = link_lost_run.run
    dac, fault_code = run.field("dac_counts"), run.field("fault_code")
    assert dac is not None and fault_code is not None
    assert np.any(dac != 0)
    assert fault_code[-1] == int(FaultReason.LINK_LOST), fault_code[-5:]
    assert dac[-1] == 0, dac[-5:]


def test_daemon_killed_mid_run_the_board_watchdog_nulls_and_the_log_recovers(
    rig: Rig, tmp_path: Path
) -> None:
    """SIGKILL of the daemon while it drives the valve: no host sends the null, so the board's
    command watchdog must: it trips (its own measured silence is the timeout plus its polling
    latency), nulls the valve, latches WATCHDOG (structlog and control-channel status). The
    crashed MCAP log is truncated but readable, `hydrod log recover` rewrites it complete, and
    at most 1 s of samples before the kill is lost."""
    with scenario(rig) as sc:
        sc.start_daemon(duration_s=None)
        sc.wait_commanded(20)
        assert sc.status()["state"] == "ARMED"
        kill_mono_ns, kill_wall_ns = time.monotonic_ns(), time.time_ns()
        assert sc.daemon is not None
        sc.daemon.kill()
        assert sc.daemon.returncode == -signal.SIGKILL
        latched = sc.board.wait_for(
            lambda e: e.get("event") == "fault_latched" and e.get("fault") == "WATCHDOG",
            timeout_s=WAIT_S,
        )
        status = sc.wait_board(lambda s: s["fault"] == "WATCHDOG", "WATCHDOG latched")
        # The bus: the host's last word was a driven command; the null is the board's doing.
        cmds = sc.bus.valve_cmds()
        assert cmds and cmds[-1].dac_counts != 0, cmds[-3:]
    assert latched["valve_volts"] == 0.0, latched
    silence_ms = latched["info"]  # the watchdog's own measurement of the missing commands
    assert COMMAND_TIMEOUT_MS <= silence_ms < COMMAND_TIMEOUT_MS + 250, latched
    assert status["state"] == "FAULT" and status["valve_volts"] == 0.0, status

    (path,) = rig.log_paths()
    run = read_run(path)
    assert run.truncated
    contiguous_cycles(run)
    assert run.n_samples >= 15
    t_last = int(run.samples["t_mono_ns"][-1])
    assert kill_mono_ns - t_last <= 1_000_000_000, (kill_mono_ns - t_last) / 1e9
    assert kill_wall_ns - int(run.sample_log_time_ns[-1]) <= 1_000_000_000

    out = tmp_path / "recovered.mcap"
    proc = rig.cli("log", "recover", str(path), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "truncated" in proc.stdout and str(out) in proc.stdout, proc.stdout
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    fixed = read_run(out)
    assert not fixed.truncated
    assert fixed.n_samples == run.n_samples
    assert summary.statistics.message_count == (
        run.n_samples + len(run.events) + len(run.logs) + len(run.timing)
    )
    assert np.array_equal(fixed.samples["cycle"], run.samples["cycle"])


def test_sigterm_stops_cleanly_with_exit_0_and_a_finished_complete_log(rig: Rig) -> None:
    """SIGTERM mid-run: valve null and DISARM on the bus, board IDLE at 0 V, exit 0, and the
    MCAP finished: summary and footer present (mcap's own make_reader), every message counted."""
    with scenario(rig) as sc:
        daemon = sc.start_daemon(duration_s=None)
        sc.wait_commanded(15)
        daemon.signal(signal.SIGTERM)
        sc.wait_exit()
        assert sc.exit_code == EXIT_OK, daemon.tail()
        finished = daemon.named("finished")[-1]
        assert finished["reason"] == "SIGTERM" and finished["fault"] is None, finished
        assert not daemon.named("fault")
        assert_bus_ends_null(sc)
        assert_board_disarmed_at_null(sc, states=("IDLE",))
    (path,) = rig.log_paths()
    run = read_run(path)
    assert not run.truncated
    contiguous_cycles(run)
    assert run.n_samples >= 15
    kinds = [e["kind"] for e in run.events]
    assert kinds[-2:] == ["safe_stop", "finished"], kinds
    assert run.events[-2]["valve_null_sent"] is True and run.events[-2]["disarmed"] is True
    assert run.events[-1]["reason"] == "SIGTERM" and run.events[-1]["exit_code"] == 0
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        n = sum(1 for _ in reader.iter_messages())
    assert (
        summary.statistics.message_count
        == n
        == (run.n_samples + len(run.events) + len(run.logs) + len(run.timing))
    )


# ---- link faults: dropped, delayed, corrupted replies ---------------------------------------


def missed_run(run: RunData) -> tuple[np.ndarray, np.ndarray]:
    missed, dac = run.field("missed"), run.field("dac_counts")
    assert missed is not None and dac is not None
    return missed, dac


def assert_isolated_misses(run: RunData, n: int) -> None:
    """`n` consecutive missed cycles logged as such (NaN measurements, the valve null:
    safety.missed_sample_command's default), and the run went on."""
    missed, dac = missed_run(run)
    (idx,) = np.nonzero(missed)
    assert idx.size == n, idx
    assert np.array_equal(idx, np.arange(idx[0], idx[0] + n)), idx
    y = run.field("y_mm")
    assert y is not None and np.all(np.isnan(y[idx]))
    assert np.all(dac[idx] == 0)  # no measurement, no drive
    assert idx[-1] < run.n_samples - 3  # and the loop carried on afterwards
    assert run.timing and max(t["missed_total"] for t in run.timing) == n, run.timing


def test_dropped_replies_within_the_budget_are_counted_missed_and_the_run_continues(
    rig: Rig,
) -> None:
    """2 SAMPLEs dropped (budget 3): two missed cycles in the log, no fault, exit 0."""
    with run_fault(rig, {"kind": "drop_replies", "count": 2}) as sc:
        run = assert_clean_duration(sc)
        assert_isolated_misses(run, 2)
        assert sc.status()["dropped"] == 2
        assert sc.daemon is not None and sc.daemon.named("sample_missed")


def test_dropped_replies_beyond_the_budget_fault_missed_samples(rig: Rig) -> None:
    """5 SAMPLEs dropped in a row (budget 3): MISSED_SAMPLES at the third, valve null, exit 1."""
    with run_fault(rig, {"kind": "drop_replies", "count": 5}, duration_s=20.0) as sc:
        run = assert_stopped_on(sc, FaultReason.MISSED_SAMPLES)
        missed, _ = missed_run(run)
        assert missed.sum() == 3
        assert_board_disarmed_at_null(sc, states=("IDLE",))


def test_replies_delayed_within_the_sample_timeout_are_not_missed(rig: Rig) -> None:
    """3 SAMPLEs 20 ms late (sample timeout 50 ms): used in their own cycle, nothing missed;
    the log shows the latency."""
    with run_fault(rig, {"kind": "delay_replies", "delay_ms": 20, "count": 3}) as sc:
        run = assert_clean_duration(sc)
        missed, _ = missed_run(run)
        assert missed.sum() == 0
        s2s = run.field("sync_to_sample_us")
        assert s2s is not None and np.sum(s2s >= 20_000) >= 3  # the delayed ones, at least
        assert sc.status()["delayed"] == 3


def test_replies_delayed_past_their_cycle_within_the_budget_are_missed_not_misused(
    rig: Rig,
) -> None:
    """2 SAMPLEs 70 ms late (past the 50 ms sample timeout): 2 missed cycles; the late
    SAMPLEs are counted as late and never taken for a later cycle (no SEQUENCE fault)."""
    with run_fault(rig, {"kind": "delay_replies", "delay_ms": 70, "count": 2}) as sc:
        run = assert_clean_duration(sc)
        assert_isolated_misses(run, 2)
        assert any(t["late_samples"] == 2 for t in run.timing), run.timing


def test_replies_delayed_beyond_the_budget_fault_missed_samples(rig: Rig) -> None:
    """6 SAMPLEs 70 ms late: 3 missed cycles in a row -> MISSED_SAMPLES, valve null, exit 1."""
    with run_fault(
        rig, {"kind": "delay_replies", "delay_ms": 70, "count": 6}, duration_s=20.0
    ) as sc:
        run = assert_stopped_on(sc, FaultReason.MISSED_SAMPLES)
        assert missed_run(run)[0].sum() == 3


@pytest.mark.parametrize("can_mode", ["dlc", "seq_mismatch"])
def test_corrupted_reply_within_the_budget_is_a_counted_missed_cycle(
    rig: Rig, can_mode: str
) -> None:
    """One SAMPLE corrupted on the wire (a short frame, or halves of two SYNCs): the host's
    decoder rejects it, the cycle is missed and the link error counted; the run goes on."""
    with run_fault(rig, {"kind": "corrupt_replies", "count": 1, "can_mode": can_mode}) as sc:
        run = assert_clean_duration(sc)
        assert_isolated_misses(run, 1)
        assert any(t["link_errors"] >= 1 for t in run.timing), run.timing
        assert sc.status()["corrupted"] == 1
        if can_mode == "dlc":
            assert sc.bus.bad_frames >= 1  # the recorder's decoder refuses it too


def test_corrupted_replies_beyond_the_budget_fault_missed_samples(rig: Rig) -> None:
    """4 corrupted SAMPLEs in a row: MISSED_SAMPLES, valve null, exit 1."""
    with run_fault(rig, {"kind": "corrupt_replies", "count": 4}, duration_s=20.0) as sc:
        run = assert_stopped_on(sc, FaultReason.MISSED_SAMPLES)
        assert missed_run(run)[0].sum() == 3
        assert_board_disarmed_at_null(sc, states=("IDLE",))


# ---- sensor faults --------------------------------------------------------------------------


def test_pressure_out_of_range_latches_adc_on_the_board_and_board_fault_in_hydrod(rig: Rig) -> None:
    """Transducer A reads ADC full scale: the board latches ADC (channel 0) and nulls its own
    valve; hydrod latches BOARD_FAULT with board code ADC and stops."""
    with run_fault(
        rig, {"kind": "pressure", "channel": "a", "mode": "out_of_range"}, duration_s=20.0
    ) as sc:
        assert_stopped_on(sc, FaultReason.BOARD_FAULT, FaultCode.ADC)
        latched = sc.board.named("fault_latched")
        assert latched and latched[0]["fault"] == "ADC" and latched[0]["info"] == 0, latched
        assert latched[0]["valve_volts"] == 0.0
        status = sc.status()
        assert status["state"] == "FAULT" and status["fault"] == "ADC", status
        assert_board_disarmed_at_null(sc, states=("FAULT",))


def test_pressure_above_the_hosts_limit_is_over_pressure(rig: Rig) -> None:
    """Transducer B stuck at ~225 bar: under the board's own hard limit (set to 240 bar here),
    above hydrod's max_pressure_bar (210): hydrod's own check latches OVER_PRESSURE."""
    raw_225_bar = round(225.0 / 250.0 * 4095)
    overrides = {"sim": {"over_pressure_bar": 240.0}}
    with run_fault(
        rig,
        {"kind": "pressure", "channel": "b", "mode": "stuck", "raw": raw_225_bar},
        duration_s=20.0,
        overrides=overrides,
    ) as sc:
        run = assert_stopped_on(sc, FaultReason.OVER_PRESSURE)
        p_b = run.field("p_b_bar")
        assert p_b is not None and p_b[first_fault_index(run)] > 210.0
        assert not sc.board.named("fault_latched")  # the host caught it, not the board
        assert_board_disarmed_at_null(sc, states=("IDLE",))


def test_encoder_glitch_is_a_sensor_range_fault(rig: Rig) -> None:
    """The counter jumps 60 mm between two samples (max_speed 250 mm/s allows 25 mm per
    period): hydrod calls it a glitch, SENSOR_RANGE, before the controller acts on it."""
    with run_fault(rig, {"kind": "encoder_glitch", "counts": 60_000}, duration_s=20.0) as sc:
        run = assert_stopped_on(sc, FaultReason.SENSOR_RANGE)
        assert "glitch" in fault_detail(sc)
        y = run.field("y_mm")
        assert y is not None
        k = first_fault_index(run)
        assert abs(y[k] - y[k - 1]) > 25.0
        assert_board_disarmed_at_null(sc, states=("IDLE",))


def test_encoder_glitch_detected_by_the_board_is_a_board_fault(rig: Rig) -> None:
    """A glitch the counter itself detects (quadrature error): the board latches ENCODER, hydrod
    BOARD_FAULT with board code ENCODER."""
    with run_fault(
        rig, {"kind": "encoder_glitch", "counts": 500, "detected": True}, duration_s=20.0
    ) as sc:
        assert_stopped_on(sc, FaultReason.BOARD_FAULT, FaultCode.ENCODER)
        assert sc.status()["fault"] == "ENCODER"
        assert_board_disarmed_at_null(sc, states=("FAULT",))


# ---- board reset ----------------------------------------------------------------------------


def test_board_reset_default_policy_stops_without_rearming(rig: Rig) -> None:
    """A board reset mid-run (default: no automatic re-arm, fault policy stop): hydrod latches
    BOARD_FAULT / BOARD_RESET and exits 1; the board stays in BOOT, never armed again."""
    with run_fault(rig, {"kind": "board_reset"}, duration_s=20.0) as sc:
        assert_stopped_on(sc, FaultReason.BOARD_FAULT, FaultCode.BOARD_RESET)
        status = sc.status()
        assert status["state"] == "BOOT" and status["valve_volts"] == 0.0, status
        states = [c["state"] for c in sc.board.named("state_changed")]
        assert states[-1] == "BOOT" and states.count("ARMED") == 1, states
        assert sc.bus.commands().count(Command.ARM) == 1


def test_board_reset_hold_policy_holds_null_until_sigusr1_then_resumes(rig: Rig) -> None:
    """fault_policy hold: after the reset the daemon keeps running with the valve null (every
    logged command 0 while held), until SIGUSR1 asks for a reset: HELLO, RESET_FAULT, ARM, and
    control resumes; SIGTERM then ends it with exit 0."""
    with scenario(rig, {"safety": {"fault_policy": "hold"}}) as sc:
        daemon = sc.start_daemon(duration_s=None)
        sc.wait_commanded(10)
        rig.fault({"kind": "board_reset"})
        daemon.wait_for("fault", timeout_s=WAIT_S)
        # Held: still sampling (SYNCs answered in BOOT), valve null, the board not re-armed.
        syncs = sc.status()["syncs"]
        sc.wait_board(lambda s: s["syncs"] >= syncs + 8, "8 more SYNCs while held")
        held = sc.status()
        assert held["state"] == "BOOT" and held["valve_volts"] == 0.0, held
        assert daemon.returncode is None
        daemon.signal(signal.SIGUSR1)
        daemon.wait_for("rearmed", timeout_s=WAIT_S)
        cmds = sc.status()["valid_cmds"]
        sc.wait_board(
            lambda s: s["valid_cmds"] >= cmds + 10 and s["state"] == "ARMED",
            "10 commands after the re-arm",
        )
        daemon.signal(signal.SIGTERM)
        assert sc.wait_exit() == EXIT_OK, daemon.tail()
        assert [c for c in sc.bus.commands() if c not in (Command.DISARM, Command.RELEASE)] == [
            Command.ARM,
            Command.RESET_FAULT,
            Command.ARM,
        ]
        assert sc.bus.commands()[-1] == Command.RELEASE  # the session ends at shutdown
        assert len(sc.bus.of(Hello)) == 2
    run = sc.log()
    code, dac = run.field("fault_code"), run.field("dac_counts")
    assert code is not None and dac is not None
    held_mask = code == int(FaultReason.BOARD_FAULT)
    assert held_mask.sum() >= 8 and np.all(dac[held_mask] == 0)
    k_last_held = int(np.nonzero(held_mask)[0][-1])
    assert np.all(code[k_last_held + 1 :] == 0) and np.any(dac[k_last_held + 1 :] != 0)
    kinds = [e["kind"] for e in run.events]
    assert kinds.index("fault") < kinds.index("rearmed")
    assert run.events[[e["kind"] for e in run.events].index("fault")]["board_code"] == (
        "BOARD_RESET"
    )


def test_board_reset_with_auto_rearm_reconnects_and_resumes(rig: Rig) -> None:
    """link.reconnect.auto_rearm: after the reset hydrod says HELLO again, clears the latch,
    re-arms on its own and keeps controlling to the end of --duration (exit 0)."""
    overrides = {"link": {"reconnect": {"auto_rearm": True}}}
    with run_fault(rig, {"kind": "board_reset"}, duration_s=4.0, overrides=overrides) as sc:
        daemon = sc.daemon
        assert daemon is not None
        assert sc.exit_code == EXIT_OK, daemon.tail()
        assert daemon.named("fault")[0]["board_code"] == "BOARD_RESET"
        assert daemon.named("rearmed")
        run = sc.log()
        contiguous_cycles(run)
        code, dac = run.field("fault_code"), run.field("dac_counts")
        assert code is not None and dac is not None
        k = first_fault_index(run)
        assert np.all(dac[code != 0] == 0)
        assert code[-1] == 0 and np.any(dac[k:] != 0)  # controlling again after the reset
        states = [c["state"] for c in sc.board.named("state_changed")]
        assert states.count("ARMED") >= 2 and "BOOT" in states, states
        assert sc.bus.commands().count(Command.ARM) == 2
        assert_bus_ends_null(sc)
        assert_board_disarmed_at_null(sc, states=("IDLE",))


def test_silent_board_with_auto_rearm_is_rearmed_when_it_answers_again(rig: Rig) -> None:
    """The board's transmitter goes dead for 0.8 s (it still hears the host). With
    link.reconnect.auto_rearm the daemon faults MISSED_SAMPLES (valve null, disarm), then
    reconnects once the board answers, re-arms and controls to the end of --duration."""
    overrides = {"link": {"reconnect": {"auto_rearm": True}}}
    with run_fault(
        rig, {"kind": "silence", "duration_ms": 800}, duration_s=5.0, overrides=overrides
    ) as sc:
        daemon = sc.daemon
        assert daemon is not None
        assert sc.exit_code == EXIT_OK, daemon.tail()
        assert daemon.named("fault")[0]["reason"] == "MISSED_SAMPLES"
        assert daemon.named("rearmed"), daemon.tail()
        run = sc.log()
        code, dac = run.field("fault_code"), run.field("dac_counts")
        assert code is not None and dac is not None
        k = first_fault_index(run)
        assert np.all(dac[code != 0] == 0)  # null for as long as the fault was latched
        assert code[-1] == 0 and np.any(dac[k:] != 0)
        kinds = [e["kind"] for e in run.events]
        assert kinds.index("fault") < kinds.index("rearmed")
        assert sc.status()["silenced"] > 0
        assert_bus_ends_null(sc)
        assert_board_disarmed_at_null(sc, states=("IDLE",))


# ---- protocol version -----------------------------------------------------------------------


def test_protocol_version_mismatch_is_refused_at_start_and_the_valve_never_commanded(
    rig: Rig,
) -> None:
    """A board speaking another protocol version: `hydrod run` exits 3 with a message naming
    both versions; on the bus only HELLO went out (no SYNC, ARM or VALVE_CMD); the board was
    never armed; no run log."""
    other = PROTOCOL_VERSION + 1
    with scenario(rig, {"sim": {"protocol_version": other}}) as sc:
        daemon = rig.start_daemon(sc.config, duration_s=3.0)
        sc.daemon = daemon
        code = sc.wait_exit()
        # Positive marker: the recorder has read everything sent before the daemon exited,
        # so the absence checks below cannot pass by being early.
        sc.bus.sync()
        assert code == EXIT_BOARD, daemon.tail()
        assert f"v{PROTOCOL_VERSION}" in daemon.stderr and f"v{other}" in daemon.stderr
        refused = daemon.named("board_refused")
        assert refused and refused[0]["local"] == PROTOCOL_VERSION, refused
        assert refused[0]["remote"] == other and refused[0]["reason"] == "protocol_version"
        assert sc.bus.of(Hello), "the daemon never said HELLO"
        assert not sc.bus.of(ValveCmd) and not sc.bus.of(CommandMsg) and not sc.bus.of(Sync)
        status = sc.status()
        assert status["state"] == "BOOT" and status["valid_cmds"] == 0, status
        assert not any(c["state"] == "ARMED" for c in sc.board.named("state_changed"))
    assert rig.log_paths() == []


# ---- two rigs on one host -------------------------------------------------------------------


def private_bus_of(tmpdir: Path) -> tuple[str, int]:
    """The udp_multicast group and port a `hydrod run` with a `link.kind: sim` CAN link chose
    for its own virtual board, read from the board config it writes under its TMPDIR before
    it starts the board (hydrod/drivers/sim_driver.py): a listener joins long before the
    board is ready for the daemon's HELLO."""
    deadline = time.monotonic() + WAIT_S
    while True:
        for path in tmpdir.glob("hydrod-sim-*/board.yaml"):
            with contextlib.suppress(Exception):  # still being written: read it again
                transport = load_yaml(path)["sim"]["transport"]
                return str(transport["channel"]), int(transport["bus_kwargs"]["port"])
        assert time.monotonic() < deadline, f"no board config under {tmpdir}"
        time.sleep(0.01)


def test_two_sim_can_rigs_on_one_host_do_not_hear_each_other(rig: Rig) -> None:
    """Two `hydrod run` with `link: {kind: sim, transport: can}` at once (two engineers, or two
    CI jobs, on one machine): each daemon's virtual board gets its own udp_multicast group and
    port, so neither sees the other's SYNCs or SAMPLEs: both runs end clean, nothing missed,
    no SEQUENCE fault, and each board took exactly its own daemon's commands: a listener on
    each private bus (from before the handshake: it hears the HELLO) hears only that daemon's
    session, and every VALVE_CMD the daemon logged, in order, then the safe stop's null."""
    base = {
        "link": {
            "kind": "sim",
            "transport": "can",
            "board": {"plant": {"name": "table1", "mass": "15kg"}, "y0_mm": 100.0},
        },
        "period_s": PERIOD_S,
        "reference": {"kind": "square", "amplitude_mm": 20.0, "period_s": 20.0},
        "logging": {"json_logs": True, "status_line": False},
    }
    rigs: list[tuple[Proc, Path, BusRecorder]] = []
    try:
        for name in ("a", "b"):
            path = rig.raw_config(base, name=f"sim-can-{name}.yaml")
            tmpdir = rig.workdir / f"tmp-{name}"
            tmpdir.mkdir()
            daemon = rig.start_daemon(
                path, duration_s=2.5, log_dir=rig.workdir / name, env={"TMPDIR": str(tmpdir)}
            )
            rigs.append((daemon, rig.workdir / name, BusRecorder(*private_bus_of(tmpdir))))
        for daemon, _, _ in rigs:
            daemon.wait(60)
        for _, _, bus in rigs:
            bus.sync()
        runs = [rig.read_log(log_dir) for _, log_dir, _ in rigs]
        sessions = [int(run.metadata["run"]["session"], 16) for run in runs]
        assert sessions[0] != sessions[1]
        for (daemon, _, bus), run, session in zip(rigs, runs, sessions, strict=True):
            assert daemon.returncode == EXIT_OK, daemon.tail()
            assert not daemon.named("fault"), daemon.named("fault")
            contiguous_cycles(run)
            missed = run.field("missed")
            assert missed is not None and missed.sum() == 0
            assert run.timing and max(t["late_samples"] for t in run.timing) == 0, run.timing
            assert bus.of(Hello), "the listener joined after the handshake: proves nothing"
            heard = {h.msg.session for h in bus.heard if isinstance(h.msg, HOST_MESSAGES)}
            assert heard == {session}, (heard, sessions)
            logged = list(
                zip(run.samples["seq"].tolist(), run.samples["dac_counts"].tolist(), strict=True)
            )
            cmds = [(c.seq, c.dac_counts) for c in bus.valve_cmds()]
            assert cmds[: len(logged)] == logged and len(cmds) == len(logged) + 1, (
                len(cmds),
                len(logged),
            )
            assert cmds[-1][1] == 0 and any(d != 0 for _, d in logged)
            assert len(bus.messages(Sync)) == run.n_samples
    finally:
        for _, _, bus in rigs:
            bus.close()

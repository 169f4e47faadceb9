"""Tracking the paper's square wave in real time, board and daemon as two processes.

The scenario is the paper's (Fig. 9/10, derivation §9): a 20 mm square wave of period 20 s,
starting high, MRAC with static and Coulomb compensation (mode `both`) starting 40 % off its
nominal parameters, 10 Hz, 32 s of real time (1.6 periods: three steps, two full rests) on
python-can udp_multicast, against the table1 15 kg plant and the hydraulic 15 kg plant. Both
pairs of processes run at once (a module fixture) so the suite pays ~35 s, not ~70 s.

Where the bounds come from. The same discrete closed loop is run in-process first (sim_target's
plant stepped with a ZOH of the daemon's own controller, built from the same config, as the
Fig. 10 benchmark does): for table1 this *is* the loop the board runs (a discrete plant stepped
once per period), for the hydraulic plant it is the loop without the 1-6 ms of bus and process
latency between SYNC and the command. Measured on this machine, table1: RMS e 0.093 mm, max |e|
0.81 mm; hydraulic: 0.24 mm and 1.77 mm. The over-the-bus run must stay within 2x of these
(margin for timing: a late command shifts one ZOH interval), and the rest-error and parameter
bounds are stated per test.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from harness import (
    Proc,
    Rig,
    answered,
    assert_misses_within_budget,
    deep_merge,
    unwrap_u8,
)

from firmware_protocol import CanLink
from firmware_protocol.messages import (
    PROTOCOL_VERSION,
    Command,
    CommandAck,
    CommandMsg,
    Hello,
    Identify,
    Sample,
    Sync,
    ValveCmd,
)
from firmware_protocol.scaling import Calibration
from hydrod.config import HydrodConfig, load_config
from hydrod.control.reference import Square
from hydrod.daemon import build_control
from hydrod.paper.experiments import Trace, simulate, square_wave_metrics
from sim_target.plants.hydraulic import HydraulicPlant
from sim_target.plants.linearise import friction_in_volts, linearise
from sim_target.plants.table1 import Table1Params
from sim_target.process import build_plant

DURATION_S = 32.0
PERIOD_S = 0.1
N_CYCLES = round(DURATION_S / PERIOD_S)
HALF = round(10.0 / PERIOD_S)  # samples per half period of the square wave
Y0_MM = 100.0
AMPLITUDE_MM = 20.0
#: margin of the over-the-bus figures over the in-process loop's (see the module docstring)
MARGIN = 2.0
FRICTION_KEYS = ("f_s_pos_volts", "f_s_neg_volts", "f_c_pos_volts", "f_c_neg_volts")


def hydraulic_controller_overrides() -> dict[str, Any]:
    """The hydraulic plant's own linearised nominal model and valve-referred friction
    (sim_target.plants.linearise, PLANTS.md), as the controller's nominal values: Table 1's
    b0 is 8x smaller than this plant's, which would pin α̂0 at its projection bound."""
    params = HydraulicPlant.from_config({"mass": "15kg"}).params
    lm = linearise(params)
    fr = friction_in_volts(params)
    return {
        "nominal": {"a1": lm.a1, "a2": lm.a2, "b0": lm.b0, "b1": lm.b1},
        "friction": {k: float(getattr(fr, k)) for k in FRICTION_KEYS},
    }


@dataclass
class Tracked:
    plant: str
    cfg: HydrodConfig
    board: Proc
    daemon: Proc
    run: Any
    pure: Trace
    pure_metrics: dict[str, float]
    true_friction_max_volts: float
    true_b0: float


def _pure_loop(cfg: HydrodConfig) -> Trace:
    """The same controller (built from the run's config) on the same plant, in-process."""
    assert cfg.sim is not None
    ref = cfg.reference
    square = Square(ref.amplitude_mm, ref.period_s, Y0_MM, True, cfg.period_s)  # type: ignore[union-attr]
    return simulate(
        build_plant(cfg.sim),
        build_control(cfg).controller,
        square,
        N_CYCLES,
        Y0_MM,
        quantum_mm=cfg.calibration.encoder_mm_per_count,
    )


@pytest.fixture(scope="module")
def tracked(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Tracked]]:
    rig = Rig(tmp_path_factory.mktemp("tracking"))
    try:
        hyd = HydraulicPlant.from_config({"mass": "15kg"}).params
        hyd_friction = friction_in_volts(hyd)
        t1 = Table1Params.preset("15kg")
        plants = {
            "table1": (
                {"sim": {"plant": {"name": "table1", "mass": "15kg"}, "y0_mm": Y0_MM}},
                max(t1.f_s_pos_volts, t1.f_s_neg_volts, t1.f_c_pos_volts, t1.f_c_neg_volts),
                t1.b0,
            ),
            "hydraulic": (
                {
                    "sim": {"plant": {"name": "hydraulic", "mass": "15kg"}, "y0_mm": Y0_MM},
                    "controller": hydraulic_controller_overrides(),
                },
                max(getattr(hyd_friction, k) for k in FRICTION_KEYS),
                linearise(hyd).b0,
            ),
        }
        started: dict[str, tuple[Path, Proc, Proc, Path]] = {}
        for name, (overrides, _, _) in plants.items():
            scenario = {
                "reference": {
                    "kind": "square",
                    "amplitude_mm": AMPLITUDE_MM,
                    "period_s": 20.0,
                    "start_high": True,
                },
                "controller": {"mode": "both", "initial_relative_error": 0.4},
            }
            path = rig.config(deep_merge(scenario, overrides), name=f"{name}.yaml")
            board = rig.start_board(path)
            logs = rig.workdir / f"runs-{name}"
            started[name] = (path, board, rig.start_daemon(path, DURATION_S, log_dir=logs), logs)
        out: dict[str, Tracked] = {}
        for name, (path, board, daemon, logs) in started.items():
            daemon.wait(DURATION_S + 90)
            cfg = load_config(path)
            pure = _pure_loop(cfg)
            out[name] = Tracked(
                name,
                cfg,
                board,
                daemon,
                rig.read_log(logs),
                pure,
                square_wave_metrics(pure, HALF),
                plants[name][1],
                plants[name][2],
            )
        yield out
    finally:
        rig.close()


def _e(run: Any) -> np.ndarray:
    """e = x - y of the answered cycles (a missed cycle has no y)."""
    ok = answered(run)
    return np.asarray(run.samples["x_mm"][ok] - run.samples["y_mm"][ok], dtype=float)


def _warnings(proc: Proc) -> list[dict[str, Any]]:
    return [e for e in proc.events if e.get("level") in ("warning", "error")][:10]


def assert_every_cycle_logged(t: Tracked) -> None:
    """Exit 0 at the duration; cycle index 0..N-1 and the unwrapped u8 SYNC sequence both
    without a gap; a missed sample (if any) still a logged row, within the daemon's budget
    (harness.assert_misses_within_budget); >= 30 s of wall time from first to last sample."""
    assert t.daemon.returncode == 0, t.daemon.tail()
    (finished,) = t.daemon.named("finished")
    # what the daemon warned about (overruns, missed samples): the first thing to read when
    # one of these fails
    why = f"{t.plant}: {finished}; warnings: {_warnings(t.daemon)}"
    assert finished["reason"] == "duration", why
    run = t.run
    assert not run.truncated
    n = run.n_samples
    assert n == finished["cycles"] and abs(n - N_CYCLES) <= 1, why
    assert np.array_equal(run.samples["cycle"], np.arange(n)), why
    seq = unwrap_u8(run.samples["seq"].tolist())
    assert seq[0] == run.samples["seq"][0] and np.all(np.diff(seq) == 1), why
    assert seq[-1] - seq[0] == n - 1 and n > 256  # the u8 really wrapped at least once
    assert_misses_within_budget(run, finished)
    assert np.all(run.samples["fault_code"] == 0)
    wall_s = (run.samples["t_mono_ns"][-1] - run.samples["t_mono_ns"][0]) / 1e9
    assert wall_s >= 30.0 - PERIOD_S
    ok = answered(run)
    mono_s = run.samples["t_mono_ns"][ok].astype(float) / 1e9
    board_us = run.samples["t_board_us"][ok].astype(float)
    board_s = (board_us[-1] - board_us[0]) / 1e6
    wall_s = mono_s[-1] - mono_s[0]
    # The board's µs clock runs with the host's (both ends' latencies at the first and the
    # last sample enter the difference: a few ms, more on a loaded machine).
    assert abs(board_s - wall_s) < 0.2, (board_s, wall_s)


def assert_tracks_like_the_pure_loop(t: Tracked) -> dict[str, float]:
    """RMS and max |e| within MARGIN x the in-process loop's, checked with a diagnostic."""
    e = _e(t.run)
    rms = math.sqrt(float(np.mean(e**2)))
    max_abs = float(np.max(np.abs(e)))
    why = (
        f"{t.plant}: rms {rms:.4f} / max {max_abs:.4f} mm over the bus vs the in-process "
        f"loop's {t.pure_metrics['rms_mm']:.4f} / {t.pure_metrics['max_abs_mm']:.4f} mm; "
        f"{int(np.sum(~answered(t.run)))} samples missed; warnings {_warnings(t.daemon)}"
    )
    assert rms <= MARGIN * t.pure_metrics["rms_mm"], why
    assert max_abs <= MARGIN * t.pure_metrics["max_abs_mm"], why
    w = t.run.samples["w_volts"][answered(t.run)]
    assert np.all(np.isfinite(w)) and np.max(np.abs(w)) <= t.cfg.controller.w_max_volts
    return {"rms": rms, "max_abs": max_abs}


def assert_rests_within(t: Tracked, rest_mm: float) -> None:
    """At the end of each full half period (t = 10, 20, 30 s) the rod is within `rest_mm`
    of r (the reference model is at r to 1e-9 by then: 2 % settling in 1.46 s)."""
    r, y = t.run.samples["r_mm"], t.run.samples["y_mm"]
    ok = answered(t.run)
    # the last answered sample of each half period (a missed one has no y)
    ends = [
        max(k for k in range(end - 5, end + 1) if ok[k])
        for end in (HALF - 1, 2 * HALF - 1, 3 * HALF - 1)
    ]
    errors = [abs(float(r[k] - y[k])) for k in ends]
    assert max(errors) <= rest_mm, f"{t.plant}: |r - y| at the rests {errors} > {rest_mm} mm"
    # and r really was the square wave around the start position
    first_high, first_low = (
        next(k for k in range(start, start + 5) if ok[k]) for start in (0, HALF)
    )
    assert r[first_high] == pytest.approx(Y0_MM + AMPLITUDE_MM)
    assert r[first_low] == pytest.approx(Y0_MM)


def assert_parameters_bounded(t: Tracked) -> None:
    """θ̂ finite; α̂0 inside its projection box [1/3, 3]·α̂0(0) (config alpha0_bounds) and,
    at the end, closer to the plant's true 1/b0 than its 40 %-off start 1/(1.4·b0); every
    friction estimate within [-0.5, 2]·(the plant's largest true valve-referred friction):
    f̂_c- may dip below 0 by about β̂·f̂_c+ (the projection is exact only up to that,
    derivation §8), and an estimate beyond twice the true break-away would over-compensate
    into a limit cycle."""
    ok = answered(t.run)
    s = {key: np.asarray(col)[ok] for key, col in t.run.samples.items()}
    for i in range(10):
        assert np.all(np.isfinite(s[f"theta_{i}"]))
    a0 = s["theta_0"].astype(float)
    lo, hi = t.cfg.controller.adaptation.alpha0_bounds
    assert np.all(a0 >= lo * a0[0] - 1e-9) and np.all(a0 <= hi * a0[0] + 1e-9)
    truth = 1.0 / t.true_b0
    assert abs(a0[-1] - truth) < abs(a0[0] - truth), (a0[0], a0[-1], truth)
    f_max = t.true_friction_max_volts
    for key in FRICTION_KEYS:
        f = s[key].astype(float)
        assert np.all(f >= -0.5 * f_max) and np.all(f <= 2.0 * f_max), (key, f.min(), f.max())


def test_table1_15kg_tracks_the_square_wave_for_30_s_over_the_bus(
    tracked: dict[str, Tracked],
) -> None:
    """table1 15 kg (the paper's own setting): every cycle logged; e within 2x the in-process
    loop's RMS and max; at each rest |r - y| <= 0.01 mm (10 encoder counts: the in-process loop
    rests within 2 counts at 32 s, the issue's 120-s target is 1 count); parameters bounded."""
    t = tracked["table1"]
    assert_every_cycle_logged(t)
    assert_tracks_like_the_pure_loop(t)
    assert_rests_within(t, 0.01)
    assert_parameters_bounded(t)


def test_hydraulic_15kg_tracks_the_square_wave_for_30_s_over_the_bus(
    tracked: dict[str, Tracked],
) -> None:
    """The nonlinear hydraulic 15 kg plant with its own linearised nominal model: every cycle
    logged; e within 2x the in-process loop's; at each rest |r - y| <= 0.1 mm (0.5 % of the
    step: the in-process loop rests within 0.024 mm, but at rest this loop hunts across the
    valve overlap and a real-time plant takes each command 1-6 ms late); parameters bounded;
    port pressures stay inside the transducer span and below the board's over-pressure."""
    t = tracked["hydraulic"]
    assert_every_cycle_logged(t)
    assert_tracks_like_the_pure_loop(t)
    assert_rests_within(t, 0.1)
    assert_parameters_bounded(t)
    assert t.cfg.sim is not None
    for key in ("p_a_bar", "p_b_bar"):
        p = t.run.samples[key][answered(t.run)]
        assert np.all(p > 0.0) and np.all(p < t.cfg.sim.over_pressure_bar)


# ---- the board's side of the discrete loop ------------------------------------------------


def _await(link: CanLink, kind: type, timeout_s: float = 5.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = link.recv(0.05)
        if isinstance(msg, kind):
            return msg
    raise AssertionError(f"no {kind.__name__} from the board within {timeout_s} s")


class Host:
    """This test process as the host: firmware_protocol's CanLink on the board's bus, SYNCs
    sent at chosen times of the board's own µs clock, the command 20 ms after each SYNC."""

    CMD_AFTER_SYNC_US = 20_000
    SESSION = 7  # this host's session (PROTOCOL.md §9.1)

    def __init__(self, rig: Rig) -> None:
        assert rig.group is not None and rig.udp_port is not None
        self.bus = can.Bus(interface="udp_multicast", channel=rig.group, port=rig.udp_port)
        self.link = CanLink(self.bus, 1, role="host")
        self.cal = Calibration()
        self.seq = 0
        # The board's clock against ours, from one SYNC (before the session proper: HELLO
        # starts a new session afterwards).
        self.link.send(Hello(PROTOCOL_VERSION, self.SESSION))
        _await(self.link, Identify)
        t_host_us = time.monotonic_ns() // 1000
        self.link.send(Sync(self.seq, self.SESSION))
        self.board_minus_host_us = int(_await(self.link, Sample).board_time_us) - t_host_us
        self.seq += 1

    def start_session(self) -> None:
        self.link.send(Hello(PROTOCOL_VERSION, self.SESSION))
        _await(self.link, Identify)
        self.link.send(CommandMsg(Command.ARM, self.SESSION))
        assert _await(self.link, CommandAck).state.name == "ARMED"

    def end_session(self) -> None:
        self.link.send(CommandMsg(Command.DISARM, self.SESSION))
        _await(self.link, CommandAck)

    def board_now_us(self) -> int:
        return time.monotonic_ns() // 1000 + self.board_minus_host_us

    def _until(self, board_us: int) -> None:
        while self.board_now_us() < board_us:
            time.sleep(0.0002)

    def period(self, sync_board_us: int, w_volts: float) -> int:
        """One host period: SYNC at `sync_board_us` (board clock), its SAMPLE's encoder count,
        then the command `w_volts` 20 ms after the SYNC."""
        self._until(sync_board_us)
        self.link.send(Sync(self.seq & 0xFF, self.SESSION))
        count = int(_await(self.link, Sample).encoder_count)
        self._until(sync_board_us + self.CMD_AFTER_SYNC_US)
        self.link.send(ValveCmd(self.seq & 0xFF, self.cal.volts_to_dac(w_volts), self.SESSION))
        self.seq += 1
        return count

    def pulse_response(self, first_sync_board_us: int, T_us: int) -> tuple[int, int, list[int]]:
        """Periods from `first_sync_board_us` every T_us; once the rod has rested 3 samples,
        +5 V for one period. (increment into the pulse SYNC, increment to the next, counts)."""
        counts: list[int] = []
        pulse_at: int | None = None
        for i in range(40):
            at_rest = len(counts) >= 2 and counts[-1] == counts[-2]
            counts.append(
                self.period(
                    first_sync_board_us + i * T_us,
                    0.0 if pulse_at is not None or not at_rest else 5.0,
                )
            )
            if pulse_at is None and at_rest:
                pulse_at = i
            if pulse_at is not None and i == pulse_at + 1:
                break
        assert pulse_at is not None, f"the rod never came to rest: {counts}"
        return (
            counts[pulse_at] - counts[pulse_at - 1],
            counts[pulse_at + 1] - counts[pulse_at],
            counts,
        )

    def close(self) -> None:
        self.bus.shutdown()


def _expected_first_increment_counts(cfg: HydrodConfig) -> int:
    p = Table1Params.preset("15kg")
    return round(p.b0 * (5.0 - p.f_s_pos_volts) / cfg.calibration.encoder_mm_per_count)


def test_a_command_drives_the_next_sample_whatever_the_sync_phase(rig: Rig) -> None:
    """The discrete model y(k+1) = f(y(k), m(k)) needs the command sent after SYNC k to drive
    the plant until SYNC k+1. This test is the host itself (`Host`) and runs two sessions whose
    SYNCs sit at different phases of the board's own µs clock: 10 ms before a whole period of
    board time (the command, 20 ms after the SYNC, then lands after that boundary), and mid-way.
    From rest, one +5 V command must show at the very next SYNC as the table1 increment
    b0·(5 V - f_s+) = 0.2174 mm/V · 4 V = 0.870 mm (870 counts), the SYNC before showing none.
    (A board stepping its discrete plant on its own clock delays the command by one period at
    the first phase, and the MRAC, designed for d = 1, then oscillates with tens of mm of error.)"""
    cfg_path = rig.config()
    expected = _expected_first_increment_counts(load_config(cfg_path))
    rig.start_board(cfg_path)
    T_us = round(PERIOD_S * 1e6)
    host = Host(rig)
    try:
        for phase_us in (90_000, 40_000):
            host.start_session()
            first = (host.board_now_us() // T_us + 2) * T_us + phase_us
            before, after, counts = host.pulse_response(first, T_us)
            assert before == 0, (phase_us, counts)
            assert abs(after - expected) <= 2, (
                f"SYNC at {phase_us / 1000} ms of the board's period: +5 V moved the rod "
                f"{after} counts by the next SYNC, expected {expected} (counts {counts})"
            )
            host.end_session()
    finally:
        host.close()


def test_a_command_drives_the_next_sample_after_the_host_shifts_its_syncs(rig: Rig) -> None:
    """PROTOCOL.md §8: the sample period is 'set by the host alone, by when it sends SYNC'; the
    board makes no assumption about it. So after a host moves its SYNC schedule within a
    session (here by 45 ms, once: a loop restarted after a stall, clock drift on a rig), a
    command must still drive the next sample: the same 870-count response as above."""
    cfg_path = rig.config()
    expected = _expected_first_increment_counts(load_config(cfg_path))
    rig.start_board(cfg_path)
    T_us = round(PERIOD_S * 1e6)
    host = Host(rig)
    try:
        host.start_session()
        first = (host.board_now_us() // T_us + 2) * T_us
        for i in range(3):
            host.period(first + i * T_us, 0.0)
        before, after, counts = host.pulse_response(first + 3 * T_us + 45_000, T_us)
        assert before == 0, counts
        assert abs(after - expected) <= 2, (
            f"after a 45 ms shift of the SYNC schedule +5 V moved the rod {after} counts by "
            f"the next SYNC, expected {expected} (counts {counts})"
        )
        host.end_session()
    finally:
        host.close()

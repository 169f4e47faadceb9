"""The adversarial HIL scenarios: a hostile third process on the rig's bus, and the verdicts.

Shared by tests/hil/test_adversarial.py (each scenario as a specification) and
bench/attacks.py (the same scenarios N times: the measured table of README and
docs/safety.md). Everything is separate processes judged by what they emit, as in
tests/hil/harness.py:

* the virtual board (`hydrod sim` on a config's `sim:` section; a fresh process per scenario,
  so its counters and state belong to that scenario alone) and its control socket
  (`query_status`: state, valve volts, valid / stale / foreign command counts, link errors;
  fault injection);
* the daemon (`hydrod run`): structlog lines, exit status, MCAP log;
* the attacker (tests/hil/attacker.py, one process per `Arena`), driven over its control
  socket; it reports every attack frame with its monotonic send time;
* a passive python-can listener (bus_recorder.BusRecorder) on the same ff11:: group and port.

`Arena.run(scenario)` returns an `Outcome`: the figures (detection latency in periods and ms,
when the daemon's null reached the bus, how long the board may have held a foreign command)
and `verdict()`, the checks every scenario must pass:

* the expected fault (reason code; board code for BOARD_FAULT) or no fault where none is due;
* the valve null within one period of the detection: the detecting cycle's dac_counts is 0 in
  the MCAP log, and so are all after it; the board, polled through the run, drives 0 V from
  one period after the detection on, and after the run it is not ARMED;
* the log complete to the fault: closed cleanly, every cycle logged (no gap beyond the skips
  the daemon reported), the fault event on the detecting cycle;
* nothing applied from the foreigner (attacks from the attacker process): every VALVE_CMD of
  the daemon was valid on the board and nothing else was (valid commands = the daemon's: one
  per logged cycle and the safe stop's null), every other session's was counted foreign, and
  the board's DAC, polled all run long, only ever held a value the daemon commanded. The one
  exception is a command under a copied session (PROTOCOL.md §16: the board applies the first
  command of a period; the owner's own command then overrides it): there the exposure is
  measured (`foreign_exposure_ms`).

"Periods" are counted in logged cycles (a cycle skipped by a stalled host is no period the
attack had to wait for). Lockstep boards by default (`Arena(timing="lockstep")`: the plant
waits for the host, so a loaded CI machine cannot turn a slow cycle into a fault the scenario
did not cause); bench/attacks.py uses a realtime board at the rig's 10 Hz for its figures.
"""

from __future__ import annotations

import contextlib
import math
import statistics
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from bus_recorder import BusRecorder, Heard
from harness import (
    DEFAULT_START_TIMEOUT_S,
    Proc,
    Rig,
    deep_merge,
    hydrod_argv,
    load_yaml,
    write_yaml,
)

from firmware_protocol import (
    CommandAck,
    FaultCode,
    Hello,
    Session,
    SessionResult,
    Sync,
    ValveCmd,
)
from firmware_protocol import Fault as FaultFrame
from hydrod.logs.read import RunData, read_run
from hydrod.safety import FaultReason

HERE = Path(__file__).resolve().parent
ATTACKER = HERE / "attacker.py"
NODE_ID = 1
#: The rig's control period (the base config's) and the command the attacker sends.
PERIOD_S = 0.1
FOREIGN_DAC = 2047  # +10 V: full scale of the 12-bit DAC
VOLTS_PER_COUNT = 10.0 / 2047
#: How long a step waits for a process (not a performance bound: a loaded 2-core machine).
WAIT_S = 30.0
#: Valid commands the board must have taken from the daemon before the attack starts.
CYCLES_BEFORE_ATTACK = 10
#: How often the board is polled while a scenario runs.
POLL_S = 0.01

Timing = Literal["lockstep", "realtime"]
Kind = Literal["attacker", "board_reset", "second_daemon", "take_over"]


# ---- scenarios -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Expect:
    """One acceptable ending: the daemon's latched fault (None: no fault) and, for
    BOARD_FAULT, the board's code."""

    reason: FaultReason | None
    board_code: FaultCode | None = None

    def __str__(self) -> str:
        if self.reason is None:
            return "no fault"
        return self.reason.name + (f" ({self.board_code.name})" if self.board_code else "")


@dataclass(frozen=True)
class Scenario:
    """One attack or fault. `kind`: "attacker" sends `request` to the attacker process;
    "board_reset" injects a reset through the board's control socket; "second_daemon" starts
    another `hydrod run` on the board in use, "take_over" one with `--take-over`."""

    name: str
    label: str  # the table's "attack or fault"
    kind: Kind
    expect: tuple[Expect, ...]  # what the specification demands of the (first) daemon
    request: Mapping[str, Any] = field(default_factory=dict)
    #: the board applies the first command of a period, so a command under a copied session
    #: may be applied until the owner's own command overrides it (PROTOCOL.md §16)
    copied_session: bool = False
    #: the (first) daemon's --duration (plant s): long for the scenarios that end in a fault
    duration_s: float = 20.0
    #: the second daemon's --duration (second_daemon, take_over)
    second_duration_s: float = 2.0
    #: who detects it, how (the table's "what detects it")
    detector: str = ""
    #: config overrides for this scenario's daemon (deep-merged into the arena's config)
    overrides: Mapping[str, Any] = field(default_factory=dict)
    #: a second request to the attacker, sent once the daemon has logged its fault
    followup: Mapping[str, Any] | None = None


def _valve(session: str) -> dict[str, Any]:
    return {"op": "valve", "dac": FOREIGN_DAC, "session": session, "count": 50}


def _command(command: str, session: str) -> dict[str, Any]:
    return {"op": "command", "command": command, "session": session}


FOREIGN = Expect(FaultReason.FOREIGN_COMMANDER)
NO_FAULT = Expect(None)

SCENARIOS: tuple[Scenario, ...] = (
    Scenario(
        "valve_own",
        "VALVE_CMD +10 V answering every SYNC, own session",
        "attacker",
        (FOREIGN,),
        _valve("own"),
        detector="hydrod hears a command it did not send; the board ignores another session's",
    ),
    Scenario(
        "valve_copy",
        "VALVE_CMD +10 V answering every SYNC, copied session",
        "attacker",
        (FOREIGN, Expect(FaultReason.BOARD_FAULT, FaultCode.CONFLICTING_COMMANDER)),
        _valve("copy"),
        copied_session=True,
        detector="hydrod hears a command of its session it did not send; the board "
        "latches CONFLICTING_COMMANDER if the owner's own command differs",
    ),
    Scenario(
        "disarm_own",
        "DISARM, own session",
        "attacker",
        (FOREIGN,),
        _command("DISARM", "own"),
        detector="hydrod hears it; the board refuses it (REFUSED_NOT_OWNER)",
    ),
    Scenario(
        "disarm_copy",
        "DISARM, copied session",
        "attacker",
        (FOREIGN,),
        _command("DISARM", "copy"),
        copied_session=True,
        detector="hydrod hears it (the board obeys: valve null)",
    ),
    Scenario(
        "arm_copy",
        "ARM, copied session",
        "attacker",
        (FOREIGN,),
        _command("ARM", "copy"),
        copied_session=True,
        detector="hydrod hears it",
    ),
    Scenario(
        "reset_fault_copy",
        "RESET_FAULT, copied session",
        "attacker",
        (FOREIGN,),
        _command("RESET_FAULT", "copy"),
        copied_session=True,
        detector="hydrod hears it",
    ),
    Scenario(
        "rearm_while_held",
        "DISARM, then ARM while hydrod holds the fault (copied session)",
        "attacker",
        (FOREIGN,),
        _command("DISARM", "copy"),
        copied_session=True,
        duration_s=4.0,
        overrides={"safety": {"fault_policy": "hold"}},
        followup=_command("ARM", "copy"),
        detector="hydrod hears the DISARM; the board armed under it is disarmed again "
        "at the next SAMPLE",
    ),
    Scenario(
        "fault_frame",
        "spoofed board FAULT frame (OVER_PRESSURE)",
        "attacker",
        (Expect(FaultReason.BOARD_FAULT, FaultCode.OVER_PRESSURE),),
        {"op": "fault", "code": "OVER_PRESSURE", "info": 4000},
        detector="hydrod takes it for the board's: stops (a forgery can stop a run, not "
        "move the valve)",
    ),
    Scenario(
        "sample_copy",
        "SAMPLE replayed with the current seq, after the board's",
        "attacker",
        (Expect(FaultReason.DUPLICATE_SAMPLE),),
        {"op": "sample", "mode": "copy"},
        detector="hydrod: a second SAMPLE for one SYNC",
    ),
    Scenario(
        "sample_replay_old",
        "SAMPLE of 10 periods ago replayed ahead of the next SYNC",
        "attacker",
        # Read before its SYNC is sent (DUPLICATE_SAMPLE, issue 17) in the same cycle as its
        # latch clock going backwards (BOARD_RESTARTED): the first one found is latched. When
        # it lands before the board's answer to the current SYNC (1 run in 10 here), it is a
        # SAMPLE for a SYNC not yet sent: SEQUENCE, in the current cycle.
        (
            Expect(FaultReason.DUPLICATE_SAMPLE),
            Expect(FaultReason.BOARD_RESTARTED),
            Expect(FaultReason.SEQUENCE),
        ),
        {"op": "sample", "mode": "replay_old", "age": 10},
        detector="hydrod: read before its SYNC is sent (and its latch clock went backwards)",
    ),
    Scenario(
        "sample_forged",
        "forged plausible SAMPLE ahead of the next SYNC",
        "attacker",
        (Expect(FaultReason.DUPLICATE_SAMPLE),),
        {"op": "sample", "mode": "forged"},
        detector="hydrod: read before its SYNC is sent, in that very cycle (never used "
        "by the controller)",
    ),
    Scenario(
        "board_reset",
        "board restarted within the missed-sample budget",
        "board_reset",
        (
            Expect(FaultReason.BOARD_FAULT, FaultCode.BOARD_RESET),
            Expect(FaultReason.BOARD_RESTARTED),
            Expect(FaultReason.BOARD_STATE),
        ),
        detector="hydrod: the board's FAULT frame BOARD_RESET (also: BOOT heartbeat, "
        "its clock, not ARMED)",
    ),
    Scenario(
        "random_1khz",
        "random invalid frames and datagrams at 1 kHz for 2 s",
        "attacker",
        (NO_FAULT,),
        {"op": "random", "rate_hz": 1000, "duration_s": 2.0, "seed": 1, "host_ids": False},
        duration_s=4.5,
        detector="both ends drop and count them",
    ),
    Scenario(
        "random_1khz_host_ids",
        "the same, also malformed frames on the board's host-direction ids",
        "attacker",
        (NO_FAULT,),
        {"op": "random", "rate_hz": 1000, "duration_s": 2.0, "seed": 2, "host_ids": True},
        duration_s=4.5,
        detector="the board drops and counts them; hydrod counts them (bus_anomaly)",
    ),
    Scenario(
        "second_daemon",
        "a second `hydrod run` on the board in use",
        "second_daemon",
        (NO_FAULT,),
        duration_s=5.0,
        detector="the board refuses its HELLO (REFUSED_IN_USE); it exits 3 naming the owner",
    ),
    Scenario(
        "take_over",
        "a second `hydrod run --take-over` on the board in use",
        "take_over",
        (FOREIGN, Expect(FaultReason.BOARD_STATE)),
        detector="the first hydrod hears the forced HELLO / loses the session",
    ),
)
BY_NAME = {s.name: s for s in SCENARIOS}


# ---- what a run gave -------------------------------------------------------------------------


@dataclass(frozen=True)
class Poll:
    """One control-socket reading of the board while the scenario ran (`t_ns`: when it was
    asked, so the board's answer describes it at or after that time)."""

    t_ns: int
    state: str
    valve_volts: float


@dataclass
class Outcome:
    """One scenario's records, and the figures and verdict drawn from them."""

    scenario: Scenario
    daemon: Proc
    exit_code: int
    run: RunData
    heard: list[Heard]
    attack_sent: list[dict[str, Any]]  # the attacker's frames (t_ns, what, session, ...)
    t_attack_ns: int  # the first attack frame sent (or the injection, or the second's HELLO)
    status_before: dict[str, Any]
    status_after: dict[str, Any]
    polls: list[Poll]
    board: Proc
    flood: dict[str, int] = field(default_factory=dict)
    second: Proc | None = None  # second_daemon, take_over
    second_log_dir: Path | None = None
    session: int = 0  # the daemon's session (its run metadata)

    # -- the log

    @property
    def finished(self) -> dict[str, Any]:
        done = self.daemon.named("finished")
        assert done, self.daemon.tail()
        return done[-1]

    def column(self, name: str) -> np.ndarray:
        arr = self.run.samples.get(name)
        assert arr is not None, f"the log has no {name!r} field"
        return arr

    @property
    def fault_index(self) -> int | None:
        """The first logged cycle with a latched fault: the detecting cycle."""
        (idx,) = np.nonzero(self.column("fault_code"))
        return int(idx[0]) if idx.size else None

    @property
    def fault(self) -> dict[str, Any] | None:
        """The first `fault` event of the MCAP log."""
        faults = [e for e in self.run.events if e["kind"] == "fault"]
        return faults[0] if faults else None

    def attack_index(self) -> int:
        """The logged cycle during which the first attack frame went out: the last one whose
        SYNC was sent before it."""
        (before,) = np.nonzero(self.column("t_mono_ns") <= self.t_attack_ns)
        assert before.size, "the attack came before the first logged cycle"
        return int(before[-1])

    def t_command_ns(self, k: int) -> int:
        """When cycle `k`'s VALVE_CMD was sent (its SYNC time + SYNC->command)."""
        return int(self.column("t_mono_ns")[k]) + round(
            float(self.column("sync_to_cmd_us")[k]) * 1e3
        )

    # -- the figures

    @property
    def detection_periods(self) -> int | None:
        k = self.fault_index
        return None if k is None else k - self.attack_index()

    @property
    def detection_ms(self) -> float | None:
        """Attack frame sent -> the detecting cycle's (null) command sent."""
        k = self.fault_index
        return None if k is None else (self.t_command_ns(k) - self.t_attack_ns) / 1e6

    def null_heard_ns(self) -> int | None:
        """When the listener first heard the daemon's null (VALVE_CMD 0 of its session) at or
        after the detecting cycle's SYNC. (The attacker never sends a null.)"""
        k = self.fault_index
        if k is None:
            return None
        t_sync = int(self.column("t_mono_ns")[k])
        for h in self.heard:
            m = h.msg
            if (
                h.t_mono_ns >= t_sync
                and isinstance(m, ValveCmd)
                and m.session == self.session
                and m.dac_counts == 0
            ):
                return h.t_mono_ns
        return None

    @property
    def valve_null_ms(self) -> float | None:
        """Attack frame sent -> the daemon's null on the bus (heard by the listener)."""
        t = self.null_heard_ns()
        return None if t is None else (t - self.t_attack_ns) / 1e6

    def foreign_exposure_ms(self) -> list[float]:
        """For each attacker VALVE_CMD under the daemon's session that the board may have
        applied (no command of the daemon's for that seq was on the bus before it): how long
        until the daemon's own command for that seq (a null, or another value: the board then
        latches CONFLICTING_COMMANDER) or a board FAULT frame was; inf when nothing ended it
        (the worst case must not drop out of the list)."""
        out: list[float] = []
        heard = self.heard
        for i, h in enumerate(heard):
            m = h.msg
            if not (
                isinstance(m, ValveCmd)
                and m.session == self.session
                and m.dac_counts == FOREIGN_DAC
            ):
                continue
            if any(
                isinstance(x.msg, ValveCmd)
                and x.msg.seq == m.seq
                and x.msg.session == self.session
                and x.msg.dac_counts != FOREIGN_DAC
                for x in heard[max(0, i - 16) : i]
            ):
                continue  # the board had the daemon's command first: the copy only conflicted
            for x in heard[i + 1 :]:
                if isinstance(x.msg, FaultFrame) or (
                    isinstance(x.msg, ValveCmd)
                    and x.msg.seq == m.seq
                    and x.msg.session == self.session
                    and x.msg.dac_counts != FOREIGN_DAC
                ):
                    out.append((x.t_mono_ns - h.t_mono_ns) / 1e6)
                    break
            else:
                out.append(math.inf)
        return out

    @property
    def refusal_ms(self) -> float | None:
        """The second daemon's first HELLO -> the board's SESSION REFUSED_IN_USE (or, for a
        take-over, TAKEN_OVER_FORCED) on the bus."""
        if self.second is None:
            return None
        result = (
            SessionResult.TAKEN_OVER_FORCED
            if self.scenario.kind == "take_over"
            else SessionResult.REFUSED_IN_USE
        )
        answers = [t for t, _ in session_answers(self.heard, result) if t >= self.t_attack_ns]
        return (answers[0] - self.t_attack_ns) / 1e6 if answers else None

    def board_null_after_ms(self) -> float | None:
        """From the detecting cycle's command to the first board poll that shows 0 V and not
        ARMED (the board's own word; bounded below by the poll interval)."""
        k = self.fault_index
        if k is None:
            return None
        t = self.t_command_ns(k)
        for p in self.polls:
            if p.t_ns >= t and p.valve_volts == 0.0 and p.state != "ARMED":
                return (p.t_ns - t) / 1e6
        return None

    def detected_as(self) -> str:
        f = self.fault
        if f is None:
            return "no fault"
        code = f.get("board_code")
        return str(f["reason"]) + (f" ({code})" if code and code != "NONE" else "")

    def daemon_valve_cmds(self) -> list[ValveCmd]:
        """Every VALVE_CMD of the daemon's session on the bus except the attacker's copies."""
        copies = sum(
            1 for s in self.attack_sent if s["what"] == "valve" and s.get("session") == self.session
        )
        cmds = [
            h.msg
            for h in self.heard
            if isinstance(h.msg, ValveCmd) and h.msg.session == self.session
        ]
        if copies:
            cmds = [c for c in cmds if c.dac_counts != FOREIGN_DAC]
        return cmds

    # -- the verdict

    def verdict(self) -> None:
        """The checks of the module docstring; AssertionError naming what failed."""
        self.check_log()
        self.check_ending()
        if self.scenario.kind in ("attacker", "board_reset", "second_daemon"):
            self.check_nothing_foreign_applied()

    def check_log(self) -> None:
        """Closed cleanly, every cycle logged, and the valve driven before the attack."""
        sc, fin = self.scenario, self.finished
        assert not self.run.truncated, f"{sc.name}: the log was not closed: {self.run.files}"
        cycle = self.column("cycle")
        assert cycle.size >= CYCLES_BEFORE_ATTACK, f"{sc.name}: only {cycle.size} cycles"
        steps = np.diff(cycle)
        assert cycle[0] == 0 and np.all(steps >= 1), f"{sc.name}: cycles out of order"
        assert int(np.sum(steps - 1)) == fin["skipped"], (
            f"{sc.name}: {int(np.sum(steps - 1))} cycles missing from the log, the daemon "
            f"reported {fin['skipped']} skipped"
        )
        assert cycle.size == fin["samples"] + fin["missed"], (cycle.size, fin)
        dac = self.column("dac_counts")
        assert np.any(dac[: self.attack_index() + 1] != 0), (
            f"{sc.name}: the valve was never driven before the attack: a vacuous run"
        )

    def check_ending(self) -> None:
        """The expected fault (or none), the valve null from the detecting cycle on, in the
        log, on the bus and on the board."""
        sc, fin = self.scenario, self.finished
        accepted = {(e.reason, e.board_code) for e in sc.expect}
        k = self.fault_index
        if k is None and (None, None) in accepted:
            assert self.exit_code == 0, f"{sc.name}: exit {self.exit_code}\n{self.daemon.tail()}"
            assert fin["fault"] is None and fin["reason"] == "duration", fin
        else:
            want = " or ".join(map(str, sc.expect))
            assert k is not None, f"{sc.name}: no fault logged, expected {want}"
            f = self.fault
            assert f is not None, self.run.events
            reason = FaultReason[f["reason"]]
            board = FaultCode[f["board_code"]] if reason == FaultReason.BOARD_FAULT else None
            assert (reason, board) in accepted, (
                f"{sc.name}: detected as {self.detected_as()}, expected {want}: {f['detail']}"
            )
            assert self.exit_code == 1, f"{sc.name}: exit {self.exit_code}"
            assert fin["fault"] == reason.name, fin
            cycle, dac = self.column("cycle"), self.column("dac_counts")
            assert f["cycle"] == int(cycle[k]), (f["cycle"], int(cycle[k]))
            assert k >= self.attack_index(), f"{sc.name}: a fault logged before the attack"
            # The detecting cycle's own command is the null, and every one after it.
            assert dac[k] == 0 and np.all(dac[k:] == 0), dac[k:]
            assert np.all(self.column("fault_code")[k:] == int(reason))
            assert any(e["kind"] == "safe_stop" for e in self.run.events), self.run.events
            assert self.null_heard_ns() is not None, f"{sc.name}: no null on the bus"
            # The board's word: its DAC at 0 V from one period after the detection on (and
            # disarmed once the run is over, below).
            t_null = self.t_command_ns(k) + round(PERIOD_S * 1e9)
            late = [p for p in self.polls if p.t_ns >= t_null and p.valve_volts != 0.0]
            assert not late, f"{sc.name}: the board still drove the valve: {late[:3]}"
        after = self.status_after
        assert after["state"] != "ARMED" and after["valve_volts"] == 0.0, after

    def check_nothing_foreign_applied(self) -> None:
        """The board's counters and DAC took the daemon's commands and nothing else (the
        module docstring; commands under a copied session: see `foreign_exposure_ms`)."""
        sc, after, before = self.scenario, self.status_after, self.status_before
        ours = self.daemon_valve_cmds()
        logged = int(self.column("cycle").size)
        assert len(ours) == logged + 1, (
            f"{sc.name}: the daemon sent {len(ours)} VALVE_CMDs for {logged} logged cycles "
            "(one each, and the safe stop's null)"
        )
        valid = after["valid_cmds"] - before["valid_cmds"]
        foreign = after["foreign_frames"] - before["foreign_frames"]
        sent_foreign = [
            s
            for s in self.attack_sent
            if s.get("session") != self.session and s["what"] in ("valve", "command")
        ]
        copies = [
            s for s in self.attack_sent if s["what"] == "valve" and s.get("session") == self.session
        ]
        if sc.kind == "board_reset":
            # After the reset nobody owns the board: the daemon's last commands are refused.
            assert valid + foreign == len(ours) and valid < len(ours), (valid, foreign, ours)
        else:
            if not copies:  # (copies of the daemon's session are valid, or conflict: 5.3)
                assert valid == len(ours), (
                    f"{sc.name}: the board took {valid} valid commands, the daemon sent {len(ours)}"
                )
            assert foreign == len(sent_foreign), (
                f"{sc.name}: the board counted {foreign} foreign frames, the attacker sent "
                f"{len(sent_foreign)} under its own session"
            )
        assert after["stale_cmds"] == before["stale_cmds"], after
        if not copies:
            commanded = {round(int(d) * VOLTS_PER_COUNT, 9) for d in self.column("dac_counts")}
            held = {round(p.valve_volts, 9) for p in self.polls} - commanded - {0.0}
            assert not held, (
                f"{sc.name}: the board's DAC held {sorted(held)} V, which the "
                "daemon never commanded"
            )

    # -- the table

    def row(self) -> dict[str, Any]:
        exposure = self.foreign_exposure_ms()
        return {
            "scenario": self.scenario.name,
            "detected_as": self.detected_as(),
            "periods": self.detection_periods,
            "detection_ms": self.detection_ms,
            "valve_null_ms": self.valve_null_ms,
            "board_null_after_ms": self.board_null_after_ms(),
            "foreign_exposure_ms": max(exposure) if exposure else None,
            "refusal_ms": self.refusal_ms,
            "exit_code": self.exit_code,
            "second_exit_code": None if self.second is None else self.second.returncode,
            "flood": dict(self.flood),
            "board_link_errors": (
                self.status_after["link_errors"] - self.status_before["link_errors"]
            ),
            # (None: the run ended before its first timing record)
            "daemon_link_errors": max(
                (int(t["link_errors"]) for t in self.run.timing), default=None
            ),
            "sync_to_sample_median_us": float(np.nanmedian(self.run.field("sync_to_sample_us"))),  # type: ignore[arg-type]
        }

    def summary(self) -> str:
        r = self.row()

        def ms(v: float | None) -> str:
            return "-" if v is None else f"{v:.1f} ms"

        text = (
            f"{self.scenario.name}: {r['detected_as']}, detected in "
            f"{'-' if r['periods'] is None else r['periods']} period(s) / "
            f"{ms(r['detection_ms'])} after the attack, valve null on the bus "
            f"{ms(r['valve_null_ms'])} after it"
        )
        if r["foreign_exposure_ms"] is not None:
            text += f"; the board held the foreign command {ms(r['foreign_exposure_ms'])}"
        if r["refusal_ms"] is not None:
            text += (
                f"; the board answered the second daemon's HELLO in {ms(r['refusal_ms'])}"
                f", which exited {r['second_exit_code']}"
            )
        if self.flood:
            text += (
                f"; {sum(self.flood.values())} random frames, bad ones counted by hydrod "
                f"{r['daemon_link_errors']}, by the board {r['board_link_errors']}"
            )
        return text


# ---- the arena -------------------------------------------------------------------------------


class Arena:
    """One private bus with an attacker process and a listener, for a series of scenarios;
    each scenario gets a fresh board and daemon. Close it (or use `arena_at`) to stop all."""

    def __init__(
        self,
        workdir: Path,
        *,
        timing: Timing = "lockstep",
        overrides: Mapping[str, Any] | None = None,
    ) -> None:
        self.rig = Rig(workdir)
        self.timing = timing
        self.config = self.rig.config({"sim": {"timing": timing}, **dict(overrides or {})})
        data = load_yaml(self.config)
        self.group = str(data["link"]["channel"])
        self.port = int(data["link"]["bus_kwargs"]["port"])
        # Both ends, the attacker and the listener on one group and port, or nothing is proven.
        assert (self.group, self.port) == (self.rig.group, self.rig.udp_port)
        assert data["sim"]["transport"]["channel"] == self.group
        self.bus = BusRecorder(self.group, self.port, NODE_ID)
        self.attacker_socket = str(self.rig.sockdir / "attacker.sock")
        try:
            self.attacker = self.rig.spawn(
                "attacker",
                [
                    sys.executable,
                    str(ATTACKER),
                    "--channel",
                    self.group,
                    "--port",
                    str(self.port),
                    "--node-id",
                    str(NODE_ID),
                    "--control",
                    self.attacker_socket,
                ],
            )
            self.attacker.wait_for("attacker_ready", timeout_s=DEFAULT_START_TIMEOUT_S)
        except BaseException:
            self.close()
            raise
        self._n = 0

    def attack(self, request: Mapping[str, Any]) -> dict[str, Any]:
        """One request to the attacker process (see attacker.py); its answer."""
        from sim_target.control import request as control_request

        return control_request(self.attacker_socket, dict(request))

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.bus.close()
        self.rig.close()

    def run(self, sc: Scenario) -> Outcome:
        """A fresh board and `hydrod run`; the attack once the board has taken
        CYCLES_BEFORE_ATTACK commands; the records once the daemon has exited."""
        self._n += 1
        log_dir = self.rig.workdir / f"{self._n:02d}-{sc.name}"
        second_dir = log_dir / "second"
        config = self.config
        if sc.overrides:  # the same bus, board and attacker: only the daemon's settings differ
            config = write_yaml(
                self.rig.workdir / f"{self._n:02d}-{sc.name}.yaml",
                deep_merge(load_yaml(self.config), sc.overrides),
            )
        self.attack({"op": "reset"})
        board = self.rig.start_board(self.config)
        mark = self.bus.mark()
        second: Proc | None = None
        polls: list[Poll] = []
        try:
            before = self.rig.status()
            daemon = self.rig.start_daemon(config, sc.duration_s, log_dir=log_dir)
            daemon.wait_for("armed", timeout_s=WAIT_S * 2)
            self._wait_board(
                lambda s: s["valid_cmds"] >= before["valid_cmds"] + CYCLES_BEFORE_ATTACK,
                f"{CYCLES_BEFORE_ATTACK} valid commands",
            )
            t_attack = time.monotonic_ns()
            if sc.kind == "attacker":
                self.attack(sc.request)
                if sc.followup is not None:
                    daemon.wait_for("fault", timeout_s=WAIT_S)
                    self.attack(sc.followup)
            elif sc.kind == "board_reset":
                self.rig.fault({"kind": "board_reset"})
            else:
                args = [
                    "run",
                    "--config",
                    str(self.config),
                    "--log-dir",
                    str(second_dir),
                    "--duration",
                    f"{sc.second_duration_s:g}",
                ]
                if sc.kind == "take_over":
                    args.append("--take-over")
                second = self.rig.spawn("daemon", hydrod_argv(*args))
            self._poll_until_exit(daemon, sc, polls)
            exit_code = daemon.wait(10)
            if second is not None:
                second.wait(WAIT_S + sc.second_duration_s)
            self._wait_attacker_idle()
            self.bus.sync()
            after = self.rig.status()
            report = self.attack({"op": "report"})
        finally:
            board.stop()
        heard = self.bus.since(mark)
        sent = list(report["sent"])
        if sent:
            t_attack = int(sent[0]["t_ns"])
        elif second is not None:
            t_attack = self._second_hello(heard) or t_attack
        run = read_run(sorted(log_dir.glob("*.mcap")))
        session = int(run.metadata.get("run", {}).get("session", "0"), 16)
        return Outcome(
            sc,
            daemon,
            exit_code,
            run,
            heard,
            sent,
            t_attack,
            before,
            after,
            polls,
            board,
            flood=dict(report.get("flood", {})),
            second=second,
            second_log_dir=second_dir if second is not None else None,
            session=session,
        )

    def _wait_attacker_idle(self) -> None:
        """Until a random flood has ended (the board's counts are then final)."""
        deadline = time.monotonic() + WAIT_S
        while self.attack({"op": "report"})["flooding"]:
            if time.monotonic() > deadline:
                raise AssertionError("the attacker's flood did not end")
            time.sleep(0.05)

    @staticmethod
    def _second_hello(heard: Sequence[Heard]) -> int | None:
        """When the second daemon's first HELLO was on the bus (a session that is not the
        first daemon's, whose SYNCs came first)."""
        owner = next((h.msg.session for h in heard if isinstance(h.msg, Sync)), None)
        return next(
            (
                h.t_mono_ns
                for h in heard
                if isinstance(h.msg, Hello) and h.msg.session not in (owner, 0)
            ),
            None,
        )

    def _wait_board(self, pred: Callable[[dict[str, Any]], bool], what: str) -> dict[str, Any]:
        deadline = time.monotonic() + WAIT_S
        status = self.rig.status()
        while not pred(status):
            if time.monotonic() > deadline:
                raise AssertionError(f"board never reached: {what}; last status {status}")
            time.sleep(POLL_S)
            status = self.rig.status()
        return status

    def _poll_until_exit(self, daemon: Proc, sc: Scenario, polls: list[Poll]) -> None:
        """Poll the board's state and DAC until the daemon has exited."""
        deadline = time.monotonic() + sc.duration_s + WAIT_S * 2
        while daemon.returncode is None:
            if time.monotonic() > deadline:
                daemon.kill()
                raise AssertionError(f"{sc.name}: the daemon did not exit:\n{daemon.tail()}")
            t_ns = time.monotonic_ns()  # before asking: the board read its state after this
            with contextlib.suppress(Exception):  # the board may be busy: skip that poll
                s = self.rig.status()
                polls.append(Poll(t_ns, str(s["state"]), float(s["valve_volts"])))
            time.sleep(POLL_S)


@contextlib.contextmanager
def arena_at(workdir: Path, **kwargs: Any) -> Iterator[Arena]:
    arena = Arena(workdir, **kwargs)
    try:
        yield arena
    finally:
        arena.close()


# ---- helpers for the scenario-specific checks and the table ---------------------------------


def session_answers(heard: Sequence[Heard], result: SessionResult) -> list[tuple[int, Session]]:
    """(receive time, SESSION) of the board's answers with `result`."""
    return [
        (h.t_mono_ns, h.msg) for h in heard if isinstance(h.msg, Session) and h.msg.result == result
    ]


def acks_for(heard: Sequence[Heard], session: int) -> list[CommandAck]:
    return [h.msg for h in heard if isinstance(h.msg, CommandAck) and h.msg.session == session]


def median_max(values: Sequence[float | int | None]) -> tuple[float, float] | None:
    """(median, max) of the values that were measured, None if none was."""
    xs = [float(v) for v in values if v is not None and not math.isnan(float(v))]
    if not xs:
        return None
    return statistics.median(xs), max(xs)

"""`hydrod serve` as a separate process, driven over its socket, against the virtual board
process: the lifecycle, every command, refusals (wrong state, wrong user), a fault that stays
latched, kill -9 and a restart that must not move the valve, reload, the systemd watchdog
during a reconnect, and the command step of a mode switch.

Two set-ups: `link.kind: sim` (hydrod starts the lockstep board itself over a pty, at 5x:
fast and deterministic) for the lifecycle, and a separate `hydrod sim` board on a private
udp_multicast bus (real time, 10 Hz) where the board must outlive the service (kill -9) or be
recorded on the bus by a third node (test_faults.BusRecorder). systemd's notify socket is a
datagram socket this test reads continuously (NOTIFY_SOCKET, WATCHDOG_USEC).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from harness import Rig, hydrod_argv, load_yaml, write_yaml
from test_faults import BusRecorder

from firmware_protocol import Command as BoardCommand
from firmware_protocol import CommandMsg, HostHeartbeat, ValveCmd
from hydrod.lifecycle import State
from hydrod.logs.read import read_run
from hydrod.service.client import call

WAIT_S = 30.0


# ---- systemd's side -------------------------------------------------------------------------


class FakeNotify:
    """A NOTIFY_SOCKET: every datagram the service sends, with its receive time."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self.messages: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            with self._lock:
                self.messages.append((time.monotonic(), data.decode()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.sock.close()

    def texts(self) -> list[str]:
        with self._lock:
            return [m for _, m in self.messages]

    def times(self, prefix: str) -> list[float]:
        with self._lock:
            return [t for t, m in self.messages if m.startswith(prefix)]

    def wait(self, pred: Callable[[str], bool], what: str, timeout_s: float = WAIT_S) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(pred(m) for m in self.texts()):
                return
            time.sleep(0.02)
        raise AssertionError(f"no {what} on NOTIFY_SOCKET; got {self.texts()[-10:]}")

    def wait_for_after(self, first: str, then: str, timeout_s: float = WAIT_S) -> None:
        """A message starting with `then` after the last one starting with `first` (the
        service sends them from its own thread: they may arrive after its socket answer)."""

        def seen(texts: list[str]) -> bool:
            starts = [i for i, m in enumerate(texts) if m.startswith(first)]
            return bool(starts) and any(m.startswith(then) for m in texts[starts[-1] + 1 :])

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if seen(self.texts()):
                return
            time.sleep(0.02)
        raise AssertionError(f"no {then} after {first} on NOTIFY_SOCKET; got {self.texts()[-10:]}")

    def wait_count(self, prefix: str, more_than: int, timeout_s: float = WAIT_S) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if len(self.times(prefix)) > more_than:
                return
            time.sleep(0.02)
        raise AssertionError(f"no new {prefix} on NOTIFY_SOCKET; got {self.texts()[-10:]}")


# ---- the service ----------------------------------------------------------------------------


class Service:
    """One `hydrod serve` process and its socket."""

    def __init__(
        self,
        rig: Rig,
        config: Path,
        *,
        notify: FakeNotify | None = None,
        watchdog_s: float | None = None,
        name: str = "service",
    ) -> None:
        self.rig = rig
        self.socket = rig.sockdir / f"{name}.sock"
        env = {}
        if notify is not None:
            env["NOTIFY_SOCKET"] = str(notify.path)
        if watchdog_s is not None:
            env["WATCHDOG_USEC"] = str(round(watchdog_s * 1e6))
        self.proc = rig.spawn(
            "daemon",
            hydrod_argv(
                "serve",
                "--config",
                str(config),
                "--socket",
                str(self.socket),
                "--log-dir",
                str(rig.log_dir),
            ),
            env=env,
        )
        self.proc.wait_for("serving", timeout_s=60)

    def ctl(self, cmd: str, **args: Any) -> dict[str, Any]:
        return call(self.socket, {"cmd": cmd, **args}, timeout_s=WAIT_S)

    def ok(self, cmd: str, **args: Any) -> dict[str, Any]:
        answer = self.ctl(cmd, **args)
        assert answer["ok"], answer
        return answer

    def refused(self, cmd: str, **args: Any) -> str:
        answer = self.ctl(cmd, **args)
        assert not answer["ok"], answer
        return str(answer["error"])

    def status(self) -> dict[str, Any]:
        return self.ctl("status")["status"]  # type: ignore[no-any-return]

    def wait_state(self, state: str, timeout_s: float = WAIT_S) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        st = self.status()
        while st["state"] != state:
            if time.monotonic() > deadline:
                raise AssertionError(f"not {state} within {timeout_s} s: {st}\n{self.proc.tail()}")
            time.sleep(0.02)
            st = self.status()
        return st

    def wait_cycles(self, n: int) -> None:
        target = self.status()["cycle"] + n
        deadline = time.monotonic() + WAIT_S
        while self.status()["cycle"] < target:
            assert time.monotonic() < deadline, self.proc.tail()
            time.sleep(0.02)

    def stop(self) -> int:
        self.proc.signal(signal.SIGTERM)
        return self.proc.wait(WAIT_S)


def lockstep_config(rig: Rig, **overrides: Any) -> Path:
    """hydrod starts a lockstep table1 board itself (pty), 5x real time."""
    data: dict[str, Any] = {
        "link": {
            "kind": "sim",
            "transport": "serial",
            "sample_timeout_s": 0.018,
            "board": {
                "timing": "lockstep",
                "plant": {"name": "table1", "mass": "15kg"},
                "y0_mm": 100.0,
                "control_socket": str(rig.sockdir / "board.sock"),
            },
        },
        "period_s": 0.1,
        "time_scale": 5.0,
        "controller": {"mode": "both", "initial_relative_error": 0.0},
        "reference": {"kind": "square", "amplitude_mm": 10.0, "period_s": 4.0},
        # A loaded CI machine may delay a few replies: misses must not fault the lifecycle.
        "safety": {"missed_sample_budget": 10},
        "logging": {"directory": str(rig.log_dir), "json_logs": True, "status_line": False},
        "experiments": {
            "sweep": {
                "description": "a sine for the spec",
                "reference": {"kind": "sine", "amplitude_mm": 4.0, "period_s": 2.0},
                "duration_s": 4.0,
            },
            "far": {"reference": {"kind": "ramp", "start_mm": 0.0, "rate_mm_s": 20.0}},
        },
    }
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return write_yaml(rig.workdir / "service.yaml", data)


def experiment_files(rig: Rig, name: str) -> list[Path]:
    return sorted(rig.log_dir.glob(f"{name}-*.mcap"))


def meta(path: Path) -> dict[str, dict[str, str]]:
    from mcap.reader import make_reader

    with path.open("rb") as fh:
        return {m.name: dict(m.metadata) for m in make_reader(fh).iter_metadata()}


@pytest.fixture
def notify(rig: Rig) -> Iterator[FakeNotify]:
    n = FakeNotify(rig.sockdir / "notify.sock")
    try:
        yield n
    finally:
        n.close()


# ---- the lifecycle and every command --------------------------------------------------------


def test_lifecycle_every_command_and_the_refusals(rig: Rig, notify: FakeNotify) -> None:
    """Comes up IDLE (READY=1, STATUS=IDLE); each command answers with the resulting state
    or a refusal naming why; two experiments (one stopped, one to its duration) each get
    their own MCAP file, with the operator's uid and the overrides, which `hydrod report`
    reads and `hydrod replay` reproduces bit for bit; SIGTERM: STOPPING=1, exit 0."""
    svc = Service(rig, lockstep_config(rig), notify=notify)
    svc.wait_state("IDLE")
    notify.wait(lambda m: m.startswith("READY=1"), "READY=1")
    notify.wait(lambda m: m == "STATUS=IDLE", "STATUS=IDLE")
    assert svc.refused("start", experiment="sweep") == "refused: IDLE: not armed (arm first)"
    assert svc.refused("hold") == "refused: IDLE: not armed (arm first)"
    assert svc.refused("stop") == "refused: no experiment running (IDLE)"
    assert svc.refused("reset-fault") == "refused: no fault latched (IDLE)"
    assert svc.ok("disarm")["message"] == "ok: already disarmed (IDLE)"
    listed = svc.ok("experiments")["experiments"]
    assert set(listed) == {"default", "sweep", "far"}
    assert listed["sweep"]["duration_s"] == 4.0 and listed["default"]["mode"] == "both"
    assert svc.ok("arm")["state"] == "HOLDING"
    assert svc.ok("arm")["message"] == "ok: already armed (HOLDING)"
    svc.wait_cycles(10)
    assert svc.refused("start", experiment="swep").startswith(
        "refused: no experiment 'swep'; the config has: default, far, sweep"
    )
    assert svc.refused("start", experiment="sweep", set=["reference.amplitude_mm=lots"]).startswith(
        "refused: --set reference.amplitude_mm: 'lots' — input should be a valid number"
    )
    assert svc.refused("reference", set=["amplitude_mm=3"]).startswith(
        "refused: no experiment running (HOLDING)"
    )
    started = svc.ok("start", experiment="default", set=["reference.amplitude_mm=6"])
    assert started["state"] == "RUNNING" and started["log"].endswith(".mcap")
    notify.wait(lambda m: m == "STATUS=RUNNING: experiment default", "STATUS=RUNNING")
    assert svc.refused("start", experiment="sweep") == (
        "refused: experiment default is RUNNING: stop it first"
    )
    svc.wait_cycles(15)
    assert svc.ok("mode", mode="pid")["message"] == "ok: mode pid (RUNNING)"
    svc.wait_cycles(10)
    assert svc.ok("reference", set=["amplitude_mm=3"])["message"] == (
        "ok: reference switched (bumpless)"
    )
    svc.wait_cycles(10)
    assert svc.ok("mode", mode="both")["state"] == "RUNNING"
    svc.wait_cycles(10)
    st = svc.status()
    assert st["experiment"]["name"] == "default" and st["mode"] == "both"
    assert svc.ok("stop")["message"] == "ok: experiment default stopped, HOLDING"
    assert svc.ok("hold")["message"] == "ok: already HOLDING"
    assert svc.ok("start", experiment="sweep", set=["estimates=fresh"])["state"] == "RUNNING"
    svc.wait_state("HOLDING")  # its 4 s (plant time) are over
    assert svc.ok("disarm")["state"] == "IDLE"
    # the CLI, as an operator types it
    cli = rig.cli("ctl", "--socket", str(svc.socket), "--json", "status")
    assert cli.returncode == 0 and json.loads(cli.stdout)["state"] == "IDLE", cli.stderr
    cli = rig.cli("ctl", "--socket", str(svc.socket), "start", "sweep")
    assert cli.returncode == 1 and "refused: IDLE: not armed (arm first)" in cli.stderr
    assert svc.stop() == 0
    notify.wait(lambda m: m == "STOPPING=1", "STOPPING=1")

    default, sweep = experiment_files(rig, "default"), experiment_files(rig, "sweep")
    assert len(default) == 1 and len(sweep) == 1
    m = meta(default[0])
    assert m["run"]["log_kind"] == "experiment"
    assert m["experiment"]["name"] == "default"
    assert m["experiment"]["operator_uid"] == str(os.getuid())
    assert json.loads(m["experiment"]["overrides"]) == {"reference.amplitude_mm": 6}
    assert json.loads(m["config"]["json"])["reference"]["amplitude_mm"] == 6.0
    assert json.loads(meta(sweep[0])["experiment"]["estimates"]) == "fresh"
    for path in (default[0], sweep[0]):
        rep = rig.cli("replay", str(path))
        assert rep.returncode == 0 and "MATCH" in rep.stdout, rep.stdout + rep.stderr
        rep = rig.cli("report", str(path), "--json", "--out", str(rig.workdir / "report"))
        assert rep.returncode == 0, rep.stderr
    run = read_run(default)
    kinds = [e["kind"] for e in run.events]
    for kind in (
        "experiment_started",
        "mode_switched",
        "reference_switched",
        "experiment_finished",
    ):
        assert kind in kinds, kinds
    assert set(run.field("host_state").tolist()) == {int(State.RUNNING)}  # type: ignore
    # Outside the experiments the service log has every cycle: IDLE and HOLDING too.
    service = read_run(sorted(rig.log_dir.glob("service-*.mcap")))
    states = set(service.field("host_state").tolist())  # type: ignore[union-attr]
    assert {int(State.IDLE), int(State.HOLDING)} <= states
    cycles = np.concatenate(
        [service.samples["cycle"], run.samples["cycle"], read_run(sweep).samples["cycle"]]
    )
    assert len(np.unique(cycles)) == len(cycles)  # every cycle in exactly one file
    rep = rig.cli("replay", str(sorted(rig.log_dir.glob("service-*.mcap"))[0]))
    assert rep.returncode == 2 and "a service log" in rep.stderr


# ---- who may command it ---------------------------------------------------------------------


needs_setpriv = pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("setpriv") is None,
    reason="needs root and setpriv(1) to run ctl as nobody",
)


@needs_setpriv
def test_a_viewer_may_look_but_not_command_and_the_refusal_is_logged(rig: Rig) -> None:
    """`hydrod ctl` run as uid 65534 (setpriv), listed in service.viewers only: status is
    answered, arm is "permission denied" (exit 1), logged as an event with the uid; a uid in
    neither list may not even look. Decided by SO_PEERCRED, not by anything the client says."""
    os.chmod(rig.sockdir, 0o755)
    cfg = lockstep_config(
        rig, service={"socket_mode": 0o666, "viewers": [65534], "operators": ["root"]}
    )
    svc = Service(rig, cfg)
    svc.wait_state("IDLE")

    def as_nobody(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [
                "setpriv",
                "--reuid=65534",
                "--regid=65534",
                "--clear-groups",
                *hydrod_argv("ctl", "--socket", str(svc.socket), *args),
            ],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=rig.workdir,
            env={**os.environ, "HOME": "/"},
        )

    looked = as_nobody("--json", "status")
    assert looked.returncode == 0, looked.stderr
    assert json.loads(looked.stdout)["state"] == "IDLE"
    armed = as_nobody("arm")
    assert armed.returncode == 1
    assert armed.stderr.startswith("permission denied: uid 65534 (nobody)"), armed.stderr
    assert svc.status()["state"] == "IDLE"  # nothing happened
    assert svc.stop() == 0
    cfg2 = lockstep_config(rig, service={"socket_mode": 0o666, "viewers": [], "operators": []})
    svc = Service(rig, cfg2, name="strict")
    svc.wait_state("IDLE")
    looked = as_nobody("status")
    assert looked.returncode == 1 and "is not a viewer" in looked.stderr
    assert svc.stop() == 0
    denied = [
        e
        for path in sorted(rig.log_dir.glob("service-*.mcap"))
        for e in read_run([path]).events
        if e["kind"] == "permission_denied"
    ]
    assert [(e["uid"], e["cmd"]) for e in denied] == [(65534, "arm"), (65534, "status")]


# ---- a fault stays latched ------------------------------------------------------------------


def test_a_fault_stays_latched_across_start_until_reset_fault(rig: Rig) -> None:
    """An experiment ramping up at 20 mm/s from 100 mm crosses the 175 mm soft limit: SOFT_LIMIT
    latches, the experiment's file ends there, the valve is null and the board disarmed; the
    process does not exit; start and arm are refused naming the fault and its cycle until
    reset-fault (IDLE, disarmed: never back to RUNNING by itself)."""
    svc = Service(rig, lockstep_config(rig))
    svc.wait_state("IDLE")
    svc.ok("arm")
    svc.wait_cycles(5)
    svc.ok("start", experiment="far")
    st = svc.wait_state("FAULT")
    fault = st["fault"]
    assert fault["reason"] == "SOFT_LIMIT" and isinstance(fault["cycle"], int)
    expected = f"refused: FAULT latched (SOFT_LIMIT at cycle {fault['cycle']}): reset-fault first"
    assert svc.refused("start", experiment="sweep") == expected
    assert svc.refused("arm") == expected
    svc.wait_cycles(10)
    assert svc.status()["state"] == "FAULT" and svc.proc.returncode is None
    board = rig.status(str(rig.sockdir / "board.sock"))
    assert board["state"] in ("IDLE", "FAULT") and board["valve_volts"] == 0.0, board
    assert svc.ok("reset-fault")["state"] == "IDLE"
    svc.wait_cycles(5)
    st = svc.status()
    assert st["state"] == "IDLE" and st["fault"] is None and st["dac_counts"] == 0
    assert svc.stop() == 0
    far = read_run(experiment_files(rig, "far"))
    assert far.events[-1]["kind"] == "experiment_finished"
    assert far.events[-1]["reason"] == "fault SOFT_LIMIT"
    assert far.field("dac_counts")[-1] == 0  # type: ignore[index]
    assert far.field("fault_code")[-1] == 7  # type: ignore[index]


# ---- restart is never resumption ------------------------------------------------------------


def udp_service_config(rig: Rig, **overrides: Any) -> Path:
    """A separate real-time board (`hydrod sim`) on the test's own udp_multicast bus."""
    path = rig.config(
        {
            "controller": {"mode": "both", "initial_relative_error": 0.0},
            "reference": {"kind": "square", "amplitude_mm": 10.0, "period_s": 4.0},
            "experiments": {"move": {}},
            **overrides,
        }
    )
    return path


@pytest.fixture
def bus(rig: Rig) -> Iterator[Callable[[], BusRecorder]]:
    made: list[BusRecorder] = []

    def make() -> BusRecorder:
        assert rig.group is not None and rig.udp_port is not None
        made.append(BusRecorder(rig.group, rig.udp_port))
        return made[-1]

    try:
        yield make
    finally:
        for b in made:
            b.close()


def test_kill_9_then_a_restart_does_not_move_the_valve_until_arm(
    rig: Rig, bus: Callable[[], BusRecorder]
) -> None:
    """The service is killed -9 while RUNNING; the board's command watchdog nulls the valve.
    Restarted, the service comes up IDLE, sees the board's latched fault (FAULT, not
    cleared by the restart) and sends only null commands: on the bus, no non-zero VALVE_CMD
    from the restart until the operator's reset-fault and arm (ARM on the bus); then it
    holds. The host heartbeat comes every 500 ms (PROTOCOL.md), the timing record every 1 s."""
    cfg = udp_service_config(rig)
    rec = bus()
    rig.start_board(cfg)
    svc = Service(rig, cfg)
    svc.wait_state("IDLE")
    svc.ok("arm")
    svc.ok("start", experiment="move")
    svc.wait_cycles(15)
    assert any(m.dac_counts != 0 for m in rec.valve_cmds())
    svc.proc.kill()
    time.sleep(0.8)  # past the board's 300 ms command watchdog
    assert rig.status()["valve_volts"] == 0.0
    t_restart = time.monotonic_ns()
    svc2 = Service(rig, cfg, name="again")
    st = svc2.wait_state("FAULT")
    assert st["fault"]["reason"] == "BOARD_FAULT" and "WATCHDOG" in st["fault"]["detail"], st
    svc2.wait_cycles(20)
    assert svc2.refused("arm").startswith("refused: FAULT latched (BOARD_FAULT at cycle")
    svc2.ok("reset-fault")
    svc2.wait_cycles(10)
    after = [(t, m) for t, m in rec.of(ValveCmd) if t > t_restart]
    assert after and all(m.dac_counts == 0 for _, m in after), after[:5]
    t_arm = time.monotonic_ns()
    svc2.ok("arm")
    svc2.ok("start", experiment="move")
    svc2.wait_cycles(20)
    cmds = [(t, m) for t, m in rec.of(ValveCmd) if t > t_restart]
    first_moving = next(t for t, m in cmds if m.dac_counts != 0)
    arm_times = [
        t for t, m in rec.of(CommandMsg) if m.command == BoardCommand.ARM and t > t_restart
    ]
    assert arm_times and t_arm < arm_times[0] < first_moving
    beats = [t for t, _ in rec.of(HostHeartbeat) if t > t_restart]
    gaps = np.diff(beats) / 1e9
    assert gaps.size >= 6
    assert abs(float(np.mean(gaps)) - 0.5) <= 0.02, gaps
    assert gaps.max() <= 0.65, gaps  # the cycle nearest each 500 ms grid point
    assert svc2.stop() == 0
    service = read_run(sorted(rig.log_dir.glob("service-*.mcap"))[-1:])
    host_state = service.samples["host_state"]
    armed_at = int(np.nonzero(host_state == int(State.HOLDING))[0][0])
    # The first cycle already saw the board's latched fault; after reset-fault, IDLE.
    assert host_state[0] == int(State.FAULT)
    assert set(host_state[:armed_at].tolist()) == {int(State.IDLE), int(State.FAULT)}
    assert not service.samples["dac_counts"][:armed_at].any()
    t = np.array([e["log_time_ns"] for e in service.timing]) / 1e9
    assert t.size >= 3 and abs(float(np.mean(np.diff(t))) - 1.0) <= 0.05, np.diff(t)


# ---- reload ---------------------------------------------------------------------------------


def test_reload_refuses_a_bad_file_and_applies_a_good_one(rig: Rig, notify: FakeNotify) -> None:
    """A file with a typo is refused with check-config's field-naming error and changes
    nothing; one that changes the link is refused as not live; a good one (a new experiment,
    a tighter soft limit) applies at the next cycle boundary (SIGHUP as well as ctl reload);
    systemd hears RELOADING=1 with MONOTONIC_USEC, then READY=1."""
    path = lockstep_config(rig)
    good = load_yaml(path)
    svc = Service(rig, path, notify=notify)
    svc.wait_state("IDLE")
    svc.ok("arm")
    bad = dict(good, safety={"missed_sample_budget": 10, "posiiton_max_mm": 150})
    write_yaml(path, bad)
    error = svc.refused("reload")
    assert error.startswith("refused: invalid config, nothing changed:"), error
    assert "safety.posiiton_max_mm: 150 — unknown key" in error
    notify.wait(lambda m: m.startswith("RELOADING=1\nMONOTONIC_USEC="), "RELOADING=1")
    notify.wait_for_after("RELOADING=1", "READY=1")
    write_yaml(path, dict(good, period_s=0.05, link={**good["link"], "sample_timeout_s": 0.009}))
    error = svc.refused("reload")
    assert "period_s: changed: cannot change live (restart the service)" in error
    assert "link: changed: cannot change live" in error
    assert set(svc.ok("experiments")["experiments"]) == {"default", "sweep", "far"}
    new = dict(
        good,
        safety={"missed_sample_budget": 10, "position_max_mm": 170.0},
        experiments={**good["experiments"], "extra": {"duration_s": 1.0}},
    )
    write_yaml(path, new)
    # The refused reloads' datagrams may still be arriving: wait for all of theirs first.
    notify.wait_count("RELOADING=1", 1)
    notify.wait_for_after("RELOADING=1", "READY=1")
    n_reloading = len(notify.times("RELOADING=1"))
    svc.proc.signal(signal.SIGHUP)
    svc.proc.wait_for(lambda e: e.get("event") == "reload", timeout_s=WAIT_S)
    assert svc.proc.named("reload")[-1]["ok"] is True, svc.proc.named("reload")
    notify.wait_count("RELOADING=1", n_reloading)
    notify.wait_for_after("RELOADING=1", "READY=1")
    assert "extra" in svc.ok("experiments")["experiments"]
    svc.ok("start", experiment="extra")
    svc.wait_state("HOLDING")
    assert svc.stop() == 0
    events = read_run(sorted(rig.log_dir.glob("service-*.mcap"))).events
    reconf = [e for e in events if e["kind"] == "reconfigured"]
    assert len(reconf) == 1 and reconf[0]["safety"]["position_max_mm"] == 170.0
    extra = experiment_files(rig, "extra")
    assert json.loads(meta(extra[0])["config"]["json"])["safety"]["position_max_mm"] == 170.0


# ---- the watchdog while (re)connecting ------------------------------------------------------


def test_watchdog_pings_go_on_while_connecting_and_reconnecting(
    rig: Rig, notify: FakeNotify
) -> None:
    """WatchdogSec=2s (WATCHDOG_USEC): the serial cable is there but no board answers, so each
    HELLO waits its 2 s: the service stays CONNECTING, retrying, and pings all along (no
    READY=1 yet). The board comes: IDLE, READY=1. Armed, the cable is cut (the pty bridge
    killed): LINK_LOST latches (FAULT) and the service reconnects with backoff until a new
    cable and board are there, 3 s later; it stays FAULT (the latched fault is not cleared by
    the reconnect) until reset-fault. Throughout, no gap between pings exceeds 0.75 s (one
    over 2 s would be systemd killing the service mid-recovery)."""
    cfg = rig.config({"controller": {"mode": "both"}}, transport="serial")
    svc = Service(rig, cfg, notify=notify, watchdog_s=2.0)
    time.sleep(4.5)
    assert svc.status()["state"] == "CONNECTING"
    assert not any(m.startswith("READY=1") for m in notify.texts())
    board = rig.start_board(cfg)
    svc.wait_state("IDLE")
    notify.wait(lambda m: m.startswith("READY=1"), "READY=1")
    svc.ok("arm")
    svc.wait_cycles(5)
    rig.bridges[-1].proc.kill()
    st = svc.wait_state("FAULT")
    assert st["fault"]["reason"] == "LINK_LOST", st
    board.kill()
    time.sleep(3.0)
    assert svc.status()["link"].startswith("reconnecting"), svc.status()
    assert svc.refused("reset-fault").startswith("refused: FAULT latched (LINK_LOST")
    rig.pty_bridge()  # the same device paths, a new cable
    rig.start_board(cfg)
    deadline = time.monotonic() + WAIT_S
    while svc.status()["link"] != "up":
        assert time.monotonic() < deadline, svc.proc.tail()
        time.sleep(0.05)
    assert svc.status()["state"] == "FAULT"
    svc.ok("reset-fault")
    svc.wait_state("IDLE")
    pings = notify.times("WATCHDOG=1")
    assert len(pings) >= 20
    gaps = np.diff(pings)
    assert gaps.max() <= 0.75, gaps
    assert svc.stop() == 0


# ---- the command step of a mode switch ------------------------------------------------------


def test_a_mode_switch_does_not_step_the_command_measured_against_the_same_run_without_it(
    rig: Rig,
) -> None:
    """While RUNNING (lockstep board): switches both -> pid -> static. For each, the same run
    without that switch (the logged inputs up to its cycle, replayed without it: lockstep) gives
    the command the switch would have replaced; the difference is <= 0.05 V, no cycle around
    the switch is missed, and the whole experiment replays bit for bit."""
    svc = Service(rig, lockstep_config(rig))
    svc.wait_state("IDLE")
    svc.ok("arm")
    svc.wait_cycles(5)
    svc.ok("start", experiment="default")
    for mode in ("pid", "static"):
        svc.wait_cycles(25)
        svc.ok("mode", mode=mode)
    svc.wait_cycles(10)
    svc.ok("stop")
    assert svc.stop() == 0
    path = experiment_files(rig, "default")[0]
    rep = rig.cli("replay", str(path))
    assert rep.returncode == 0 and "MATCH" in rep.stdout, rep.stdout + rep.stderr
    run = read_run([path])
    switches = [e for e in run.events if e["kind"] == "mode_switched"]
    assert [e["mode"] for e in switches] == ["pid", "static"]
    volts_per_count = 10.0 / 2047
    cycle = run.samples["cycle"]
    dac = run.field("dac_counts")
    missed = run.field("missed")
    assert dac is not None and missed is not None
    for ev in switches:
        k = ev["cycle"]
        without = dac_without(path, ev)
        i = int(np.nonzero(cycle == k)[0][0])
        assert missed[i - 1 : i + 2].sum() == 0
        step_v = abs(int(dac[i]) - without) * volts_per_count
        assert step_v <= 0.05, (ev["mode"], k, int(dac[i]), without)


def dac_without(path: Path, dropped: Mapping[str, Any]) -> int:
    """The DAC count at the dropped event's cycle, replayed from the file's inputs without
    that event: the same run, without the switch."""
    from hydrod import replay as rp

    infos: list[Any] = []
    replayer: Any = None
    metadata: dict[str, dict[str, str]] = {}
    for record in rp._records([path], infos):
        if record.kind == "meta":
            name, values = record.payload
            metadata[name] = values
            continue
        if replayer is None:
            replayer = rp._start(path, metadata, infos)
        if record.kind == "event":
            ev = record.payload
            if not (ev.get("kind") == dropped["kind"] and ev.get("cycle") == dropped["cycle"]):
                replayer.event(ev)
        elif record.kind == "sample":
            s = record.payload
            if s["cycle"] == dropped["cycle"]:
                return _replayed_dac(replayer, s)
            assert replayer.sample(s) is None  # identical before the switch
    raise AssertionError(f"cycle {dropped['cycle']} not in {path}")


def _replayed_dac(replayer: Any, s: Mapping[str, Any]) -> int:
    captured: list[int] = []
    step = replayer.core.step

    def spy(*a: Any, **kw: Any) -> Any:
        res = step(*a, **kw)
        captured.append(res.dac)
        return res

    replayer.core.step = spy
    with contextlib.suppress(Exception):
        replayer.sample(s)
    return captured[0]

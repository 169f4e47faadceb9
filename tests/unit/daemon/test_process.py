"""`hydrod run` as a process: SIGTERM, sd_notify, version refusal; and the systemd unit."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from firmware_protocol.messages import Command, CommandMsg
from hydrod import daemon
from hydrod.cli import main as cli_main
from hydrod.config import parse_config
from hydrod.daemon import EXIT_BOARD, EXIT_CONFIG, run_daemon, with_overrides
from hydrod.drivers import BoardDriver, HandshakeError, make_driver
from hydrod.logs.read import read_run
from hydrod.safety import FaultReason

REPO = Path(__file__).resolve().parents[3]


def write_config(tmp_path: Path, **board: object) -> Path:
    data = {
        "link": {"kind": "sim", "transport": "serial",
                 "board": {"plant": {"name": "table1"}, "y0_mm": 100.0, **board}},
        "reference": {"kind": "square", "amplitude_mm": 20.0, "period_s": 20.0},
        "logging": {"directory": str(tmp_path / "runs"), "json_logs": True},
    }
    path = tmp_path / "hydrod.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_sigterm_stops_cleanly_with_exit_0_and_a_complete_log(tmp_path: Path) -> None:
    """SIGTERM mid-run: valve null, disarm, 'finished' logged, exit 0, log not truncated;
    READY=1 arrives on NOTIFY_SOCKET only after the board handshake, STOPPING=1 at the end."""
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify_path = str(tmp_path / "notify.sock")
    notify.bind(notify_path)
    notify.settimeout(20)
    env = {**os.environ, "NOTIFY_SOCKET": notify_path, "WATCHDOG_USEC": "400000"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "hydrod", "run", "--config", str(write_config(tmp_path))],
        stderr=subprocess.PIPE, text=True, env=env)
    try:
        messages = [notify.recv(4096).decode()]
        assert messages[0].startswith("READY=1")
        # Watchdog pets come from the running loop (WATCHDOG_USEC/4 = 100 ms apart).
        messages.append(notify.recv(4096).decode())
        assert messages[1] == "WATCHDOG=1"
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    notify.settimeout(0.5)
    rest = []
    try:
        while True:
            rest.append(notify.recv(4096).decode())
    except TimeoutError:
        pass
    assert rest[-1] == "STOPPING=1"
    assert '"event": "finished"' in err and '"reason": "SIGTERM"' in err
    run = read_run(sorted((tmp_path / "runs").glob("*.mcap")))
    assert not run.truncated
    kinds = [e["kind"] for e in run.events]
    assert kinds[-2:] == ["safe_stop", "finished"]
    safe = run.events[-2]
    assert safe["valve_null_sent"] is True and safe["disarmed"] is True
    assert run.n_samples >= 8
    assert "config" in run.metadata and "run" in run.metadata


def test_protocol_version_mismatch_is_refused_before_any_command(tmp_path: Path) -> None:
    """A board speaking protocol v1: exit 3 with a clear message, no log, valve never commanded
    (nothing was armed, so there is no run log at all)."""
    cfg = parse_config(yaml.safe_load(write_config(tmp_path, protocol_version=1).read_text()))
    outcome = run_daemon(cfg, configure_logs=False)
    assert outcome.exit_code == EXIT_BOARD
    assert outcome.log_paths == []
    assert not (tmp_path / "runs").exists() or not list((tmp_path / "runs").iterdir())


def test_a_log_directory_that_cannot_be_created_exits_2_naming_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """logging.directory below a regular file: exit 2 (a config problem) with a message that
    names logging.directory, the path and the OS's reason, not a traceback; nothing armed."""
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("")
    cfg = parse_config(yaml.safe_load(write_config(tmp_path).read_text()))
    cfg = with_overrides(cfg, log_dir=blocker / "runs")
    outcome = run_daemon(cfg, configure_logs=False)
    assert outcome.exit_code == EXIT_CONFIG
    assert outcome.log_paths == []
    err = capsys.readouterr().err
    assert "logging.directory" in err and str(blocker / "runs") in err, err


@pytest.mark.parametrize("duration", ["inf", "nan", "0", "-1"])
def test_run_refuses_a_duration_that_is_not_a_finite_positive_number(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], duration: str) -> None:
    """`hydrod run --duration inf`: exit 2 naming --duration and the value, before any board is
    started (inf got past the check, reached the loop after ARM and ended in a traceback)."""
    args = ["run", "--config", str(write_config(tmp_path)), "--duration", duration]
    assert cli_main(args) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert "--duration" in err and duration in err, err


def test_an_arm_whose_ack_never_came_is_followed_by_a_disarm(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """ARM sent but its ack lost (HandshakeError): the board may be armed, so hydrod sends
    DISARM before it exits 3 instead of leaving the board to its command watchdog."""
    calls: list[str] = []

    def driver_with_a_lost_arm_ack(link: Any) -> BoardDriver:
        driver = make_driver(link)
        real_disarm = driver.disarm

        def arm() -> None:
            driver._send(CommandMsg(command=Command.ARM, session=driver.session))
            calls.append("arm")
            raise HandshakeError("no CommandAck from the board within 2 s (ack of ARM)")

        def disarm(ack_timeout_s: float | None = None) -> bool:
            calls.append("disarm")
            return real_disarm(ack_timeout_s)

        driver.arm = arm  # type: ignore[method-assign]
        driver.disarm = disarm  # type: ignore[method-assign]
        return driver

    monkeypatch.setattr(daemon, "make_driver", driver_with_a_lost_arm_ack)
    cfg = parse_config(yaml.safe_load(write_config(tmp_path).read_text()))
    outcome = run_daemon(cfg, configure_logs=False)
    assert outcome.exit_code == EXIT_BOARD
    assert calls == ["arm", "disarm"]


def test_unreachable_can_bus_exits_3_naming_the_bus(tmp_path: Path) -> None:
    """A socketcan interface that does not exist: exit 3, the bus named on stderr."""
    path = tmp_path / "can.yaml"
    path.write_text(yaml.safe_dump({"link": {"kind": "can", "interface": "socketcan",
                                             "channel": "nocan7"},
                                    "logging": {"directory": str(tmp_path / "runs")}}))
    proc = subprocess.run([sys.executable, "-m", "hydrod", "run", "--config", str(path)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == EXIT_BOARD
    assert "nocan7" in proc.stderr


def test_systemd_unit_scores_at_most_2_in_systemd_analyze_security() -> None:
    """configs/hydrod.service: Type=notify with a watchdog, exposure <= 2.0 (offline)."""
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze is not installed (apt-get install systemd)")
    unit = REPO / "configs" / "hydrod.service"
    text = unit.read_text()
    for line in ("Type=notify", "WatchdogSec=", "Restart=on-failure", "User=hydrod",
                 "RestrictAddressFamilies=AF_CAN AF_UNIX", "LimitRTPRIO=", "LimitMEMLOCK="):
        assert line in text
    proc = subprocess.run([tool, "security", "--offline=true", str(unit)],
                          capture_output=True, text=True, timeout=60)
    line = next(ln for ln in proc.stdout.splitlines() if "Overall exposure level" in ln)
    score = float(line.split(":", 1)[1].split()[0])
    assert score <= 2.0, line


def test_a_sim_runs_logged_config_validates_back_to_the_same_config(tmp_path: Path) -> None:
    """The MCAP 'config' metadata of a `link.kind: sim` run (its json and its yaml) is a config
    `parse_config` accepts and that equals the run's; the board's transport, picked by
    `hydrod run` at start, is not part of it (no placeholder a reader has to drop)."""
    cfg = parse_config(yaml.safe_load(write_config(tmp_path).read_text()))
    cfg = cfg.model_copy(update={"duration_s": 0.3})
    outcome = run_daemon(cfg, configure_logs=False)
    assert outcome.exit_code == 0
    record = read_run(outcome.log_paths).metadata["config"]
    for text in (record["json"], record["yaml"]):
        data = yaml.safe_load(text)  # JSON is YAML
        assert "transport" not in data["link"]["board"]
        assert parse_config(data) == cfg


def _holding_config(tmp_path: Path) -> Path:
    """fault_policy hold; the board drops 4 replies (budget 3) after 10 SYNCs: MISSED_SAMPLES
    latched about 1 s into the run, and no reset ever comes."""
    path = write_config(tmp_path, faults=[{"after_syncs": 10, "fault": {
        "kind": "drop_replies", "count": 4}}])
    data = yaml.safe_load(path.read_text())
    data["safety"] = {"fault_policy": "hold"}
    path.write_text(yaml.safe_dump(data))
    return path


def _finished_line(stderr: str) -> dict[str, object]:
    import json

    lines = [json.loads(ln) for ln in stderr.splitlines() if ln.startswith("{")]
    return next(ln for ln in lines if ln.get("event") == "finished")


def test_hold_run_ending_at_its_duration_with_a_fault_latched_exits_1(tmp_path: Path) -> None:
    """`hydrod run --duration` with fault_policy hold: a fault still latched when the duration
    is over makes the exit status 1, and the finished line names it."""
    proc = subprocess.run(
        [sys.executable, "-m", "hydrod", "run", "--config", str(_holding_config(tmp_path)),
         "--duration", "2.5"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1, proc.stderr
    finished = _finished_line(proc.stderr)
    assert finished["reason"] == "duration" and finished["fault"] == "MISSED_SAMPLES"


def test_sigterm_while_holding_a_fault_exits_0_and_names_the_fault(tmp_path: Path) -> None:
    """SIGTERM while holding: a clean stop (exit 0), and the finished line carries the fault."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "hydrod", "run", "--config", str(_holding_config(tmp_path))],
        stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    try:
        assert proc.stderr is not None
        for line in proc.stderr:  # wait for the fault, then stop the daemon
            lines.append(line)
            if '"event": "fault"' in line:
                break
        proc.send_signal(signal.SIGTERM)
        _, rest = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = "".join(lines) + rest
    assert proc.returncode == 0, err
    finished = _finished_line(err)
    assert finished["reason"] == "SIGTERM" and finished["fault"] == "MISSED_SAMPLES"
    assert finished["fault_code"] == int(FaultReason.MISSED_SAMPLES)

"""`hydrod run` as a process: SIGTERM, sd_notify, version refusal; and the systemd unit."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from firmware_protocol.messages import Command, CommandMsg, Hello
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
        "link": {
            "kind": "sim",
            "transport": "serial",
            "board": {"plant": {"name": "table1"}, "y0_mm": 100.0, **board},
        },
        "reference": {"kind": "square", "amplitude_mm": 20.0, "period_s": 20.0},
        "logging": {"directory": str(tmp_path / "runs"), "json_logs": True},
    }
    path = tmp_path / "hydrod.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


class NotifyListener:
    """A NOTIFY_SOCKET read continuously, as systemd reads it (its datagram queue holds 10)."""

    def __init__(self, path: str) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(path)
        self.sock.settimeout(0.2)
        self.messages: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            with contextlib.suppress(TimeoutError):
                self.messages.append(self.sock.recv(4096).decode())

    def wait_for(self, predicate: Any, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate(self.messages):
            assert time.monotonic() < deadline, f"notify messages so far: {self.messages}"
            time.sleep(0.01)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.sock.close()


def test_sigterm_stops_cleanly_with_exit_0_and_a_complete_log(tmp_path: Path) -> None:
    """SIGTERM mid-run: valve null, disarm, 'finished' logged, exit 0, log not truncated;
    READY=1 arrives on NOTIFY_SOCKET only after the board handshake, WATCHDOG=1 while it runs,
    STOPPING=1 at the end."""
    notify_path = str(tmp_path / "notify.sock")
    notify = NotifyListener(notify_path)
    env = {**os.environ, "NOTIFY_SOCKET": notify_path, "WATCHDOG_USEC": "400000"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "hydrod", "run", "--config", str(write_config(tmp_path))],
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        notify.wait_for(lambda m: "WATCHDOG=1" in m, 30)
        assert notify.messages[0].startswith("READY=1")
        time.sleep(1.0)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
        notify.wait_for(lambda m: m[-1] == "STOPPING=1", 2)
    finally:
        if proc.poll() is None:
            proc.kill()
        notify.close()
    assert proc.returncode == 0, err
    # Watchdog pets come from the running loop, every WATCHDOG_USEC/4 = 100 ms.
    assert notify.messages.count("WATCHDOG=1") >= 8
    assert '"event": "finished"' in err and '"reason": "SIGTERM"' in err
    run = read_run(sorted((tmp_path / "runs").glob("*.mcap")))
    assert not run.truncated
    kinds = [e["kind"] for e in run.events]
    assert kinds[-2:] == ["safe_stop", "finished"]
    safe = run.events[-2]
    assert safe["valve_null_sent"] is True and safe["disarmed"] is True
    assert run.n_samples >= 8
    assert "config" in run.metadata and "run" in run.metadata


def test_protocol_version_mismatch_is_refused_before_any_command(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A board speaking protocol v1: exit 3 with a clear message, no log, and
    nothing but HELLO sent: no SYNC, no ARM, no VALVE_CMD (nothing was armed, so there is no
    run log at all)."""
    sent: list[type] = []
    real_make_driver = daemon.make_driver

    def recording_driver(link: Any) -> BoardDriver:
        driver = real_make_driver(link)
        real_send = driver._send

        def send(msg: Any) -> None:
            sent.append(type(msg))
            real_send(msg)

        driver._send = send  # type: ignore[method-assign]
        return driver

    monkeypatch.setattr(daemon, "make_driver", recording_driver)
    cfg = parse_config(yaml.safe_load(write_config(tmp_path, protocol_version=1).read_text()))
    outcome = run_daemon(cfg, configure_logs=False)
    assert outcome.exit_code == EXIT_BOARD
    assert outcome.log_paths == []
    assert sent and set(sent) == {Hello}, sent
    assert not (tmp_path / "runs").exists() or not list((tmp_path / "runs").iterdir())


def test_a_log_directory_that_cannot_be_created_exits_2_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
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
    tmp_path: Path, capsys: pytest.CaptureFixture[str], duration: str
) -> None:
    """`hydrod run --duration inf`: exit 2 naming --duration and the value, before any board is
    started (inf got past the check, reached the loop after ARM and ended in a traceback)."""
    args = ["run", "--config", str(write_config(tmp_path)), "--duration", duration]
    assert cli_main(args) == EXIT_CONFIG
    err = capsys.readouterr().err
    assert "--duration" in err and duration in err, err


def test_an_arm_whose_ack_never_came_is_followed_by_a_disarm(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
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
    path.write_text(
        yaml.safe_dump(
            {
                "link": {"kind": "can", "interface": "socketcan", "channel": "nocan7"},
                "logging": {"directory": str(tmp_path / "runs")},
            }
        )
    )
    proc = subprocess.run(
        [sys.executable, "-m", "hydrod", "run", "--config", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == EXIT_BOARD
    assert "nocan7" in proc.stderr


def test_systemd_unit_scores_at_most_2_in_systemd_analyze_security() -> None:
    """configs/hydrod.service: Type=notify with a watchdog, exposure <= 2.0 (offline)."""
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze is not installed (apt-get install systemd)")
    unit = REPO / "configs" / "hydrod.service"
    text = unit.read_text()
    for line in (
        "Type=notify",
        "WatchdogSec=",
        "Restart=on-failure",
        "User=hydrod",
        "RestrictAddressFamilies=AF_CAN AF_UNIX",
        "LimitRTPRIO=",
        "LimitMEMLOCK=",
    ):
        assert line in text
    proc = subprocess.run(
        [tool, "security", "--offline=true", str(unit)], capture_output=True, text=True, timeout=60
    )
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
    path = write_config(
        tmp_path, faults=[{"after_syncs": 10, "fault": {"kind": "drop_replies", "count": 4}}]
    )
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
        [
            sys.executable,
            "-m",
            "hydrod",
            "run",
            "--config",
            str(_holding_config(tmp_path)),
            "--duration",
            "2.5",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1, proc.stderr
    finished = _finished_line(proc.stderr)
    assert finished["reason"] == "duration" and finished["fault"] == "MISSED_SAMPLES"


def test_sigterm_while_holding_a_fault_exits_0_and_names_the_fault(tmp_path: Path) -> None:
    """SIGTERM while holding: a clean stop (exit 0), and the finished line carries the fault."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "hydrod", "run", "--config", str(_holding_config(tmp_path))],
        stderr=subprocess.PIPE,
        text=True,
    )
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


def _json_lines(err: str) -> list[dict[str, Any]]:
    """Every stderr line as a JSON object (a line that is not one fails the spec)."""
    out = []
    for line in err.splitlines():
        if line.strip():
            obj = json.loads(line)
            assert isinstance(obj, dict), line
            out.append(obj)
    return out


def test_sigterm_during_start_up_is_a_clean_stop_that_leaves_nothing_behind(tmp_path: Path) -> None:
    """SIGTERM while the virtual board is still starting: a `finished` line, exit 0, the board
    process stopped and its temporary directory gone (TMPDIR is this test's)."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "hydrod", "run", "--config", str(write_config(tmp_path))],
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        deadline = time.monotonic() + 30
        while not list(tmp.glob("hydrod-sim-*")):  # the board's start has begun
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.005)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    lines = _json_lines(err)
    finished = [x for x in lines if x["event"] == "finished"]
    assert finished and finished[-1]["reason"] == "SIGTERM" and finished[-1]["exit_code"] == 0
    assert not any(x["event"] == "armed" for x in lines)
    assert list(tmp.iterdir()) == [], "the virtual board's files were left behind"


def test_with_json_logs_every_stderr_line_is_json_and_the_error_comes_once(tmp_path: Path) -> None:
    """A board that cannot be reached (a CAN interface this machine does not have): exit 3,
    stderr is JSON lines only (jq can read it) and the error is one line with its message."""
    path = tmp_path / "can.yaml"
    path.write_text(
        yaml.safe_dump(
            {
                "link": {"kind": "can", "interface": "socketcan", "channel": "hydrod-no-such-can"},
                "logging": {"directory": str(tmp_path / "runs")},
            }
        )
    )
    proc = subprocess.run(
        [sys.executable, "-m", "hydrod", "run", "--config", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == EXIT_BOARD, proc.stderr
    lines = _json_lines(proc.stderr)
    errors = [x for x in lines if x["level"] == "error"]
    assert len(errors) == 1 and errors[0]["event"] == "board_unreachable", lines
    assert "hydrod-no-such-can" in errors[0]["message"]


def test_a_config_error_off_a_terminal_is_one_json_line(tmp_path: Path) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("link: {kind: can, node_id: 300}\n")
    proc = subprocess.run(
        [sys.executable, "-m", "hydrod", "run", "--config", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == EXIT_CONFIG
    (line,) = _json_lines(proc.stderr)
    assert line["event"] == "config_invalid" and line["level"] == "error"
    assert any("link.node_id" in e for e in line["errors"]), line


def test_run_ends_with_a_summary_and_the_command_to_look_closer(tmp_path: Path) -> None:
    """The last line of a run: cycles, missed, the tracking error, the friction estimates, the
    fault, and `hydrod report <log>` (JSON off a terminal)."""
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "hydrod",
            "run",
            "--config",
            str(write_config(tmp_path, timing="lockstep")),
            "--duration",
            "2",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    summary = _json_lines(proc.stderr)[-1]
    assert summary["event"] == "summary" and summary["cycles"] == 20 and summary["missed"] == 0
    assert 0 < summary["rms_e_mm"] <= summary["max_abs_e_mm"] < 25
    assert set(summary["friction_volts"]) == {
        "f_s_pos_volts",
        "f_s_neg_volts",
        "f_c_pos_volts",
        "f_c_neg_volts",
    }
    assert summary["fault"] is None
    log = summary["next"].removeprefix("hydrod report ")
    assert summary["next"].startswith("hydrod report ") and Path(log).is_file()

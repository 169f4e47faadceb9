"""Specification of the live view: the daemon-side tap never blocks and drops when nobody
listens; `hydrod live` serves what a real tap feeds it to a Foxglove WebSocket client that is
not ours (npm @foxglove/ws-protocol's FoxgloveClient, tests/js/live-client.mjs)."""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hydrod.live import LiveConfig, LiveTap, wire
from hydrod.logs import RunLogger, read_run
from hydrod.logs.schemas import tuple_logger

REPO = Path(__file__).resolve().parents[3]
JS = REPO / "tests" / "js"
T0_NS = 1_765_000_000_000_000_000
CHANNELS = [("/hydrod/sample", "hydrod.Sample", b'{"type":"object","properties":{}}')]


def _listener(path: Path) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    s.bind(str(path))
    s.listen(1)
    return s


def test_a_tap_with_nobody_listening_drops_at_once_and_counts(tmp_path: Path) -> None:
    tap = LiveTap(tmp_path / "none.sock", reconnect_s=3600)
    tap.advertise(CHANNELS)
    t0 = time.perf_counter()
    for k in range(1000):
        assert tap.publish("/hydrod/sample", T0_NS + k, b"{}") is False
    assert time.perf_counter() - t0 < 1.0  # no waiting (it is one failed connect in all)
    assert tap.dropped == 1000 and tap.sent == 0 and not tap.connected


def test_a_listener_gets_the_channels_first_then_every_record(tmp_path: Path) -> None:
    path = tmp_path / "live.sock"
    srv = _listener(path)
    tap = LiveTap(path)
    tap.advertise(CHANNELS)
    conn, _ = srv.accept()
    for k in range(5):
        assert tap.publish("/hydrod/sample", T0_NS + k, b'{"cycle":%d}' % k)
    assert tap.publish("/not/advertised", T0_NS, b"{}") is False
    channels, _ = wire.parse(conn.recv(wire.MAX_PACKET))
    assert channels is not None and [c.topic for c in channels] == ["/hydrod/sample"]
    got = [wire.parse(conn.recv(wire.MAX_PACKET))[1] for _ in range(5)]
    assert got == [(1, T0_NS + k, b'{"cycle":%d}' % k) for k in range(5)]
    conn.close()
    srv.close()
    tap.close()


def test_a_viewer_that_does_not_read_never_blocks_the_tap(tmp_path: Path) -> None:
    """A full socket buffer: records are dropped (counted), publish returns at once."""
    path = tmp_path / "live.sock"
    srv = _listener(path)
    tap = LiveTap(path)
    tap.advertise(CHANNELS)
    conn, _ = srv.accept()
    payload = b"x" * 8192
    t0 = time.perf_counter()
    results = [tap.publish("/hydrod/sample", T0_NS + k, payload) for k in range(2000)]
    assert time.perf_counter() - t0 < 2.0
    assert results.count(False) > 0 and tap.dropped == results.count(False)
    assert tap.connected  # behind, not gone
    conn.close()
    srv.close()
    tap.close()


def test_the_tap_reconnects_to_a_restarted_viewer_and_advertises_again(tmp_path: Path) -> None:
    path = tmp_path / "live.sock"
    clock = [0.0]
    tap = LiveTap(path, reconnect_s=1.0, clock=lambda: clock[0])
    tap.advertise(CHANNELS)  # nobody yet
    srv = _listener(path)
    assert tap.publish("/hydrod/sample", T0_NS, b"{}") is False  # not retried before 1 s
    clock[0] = 1.5
    assert tap.publish("/hydrod/sample", T0_NS, b"{}") is True
    conn, _ = srv.accept()
    assert wire.parse(conn.recv(wire.MAX_PACKET))[0] is not None
    conn.close()
    srv.close()
    os.unlink(path)
    assert tap.publish("/hydrod/sample", T0_NS, b"{}") is False  # gone: EPIPE/ECONNRESET
    srv = _listener(path)
    clock[0] = 3.0
    assert tap.publish("/hydrod/sample", T0_NS + 1, b"{}") is True
    conn, _ = srv.accept()
    assert wire.parse(conn.recv(wire.MAX_PACKET))[0] is not None  # the channels again
    assert wire.parse(conn.recv(wire.MAX_PACKET))[1] == (1, T0_NS + 1, b"{}")
    assert tap.connects == 2
    conn.close()
    srv.close()
    tap.close()


def test_live_config_defaults_and_checks() -> None:
    cfg = LiveConfig()
    assert (cfg.enabled, cfg.host, cfg.port) == (False, "127.0.0.1", 8765)
    with pytest.raises(ValueError, match="port"):
        LiveConfig(port=0)
    with pytest.raises(ValueError, match="extra"):
        LiveConfig.model_validate({"hots": "0.0.0.0"})


def _start_live(tmp_path: Path) -> tuple[subprocess.Popen[str], str, Path]:
    sock = tmp_path / "live.sock"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hydrod", "live", "--socket", str(sock), "--port", "0"],
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stderr is not None
    line = proc.stderr.readline()
    assert "serving ws://" in line, line
    url = line.split("serving ", 1)[1].split()[0]
    return proc, url, sock


def test_hydrod_live_refuses_a_second_server_on_the_same_socket(tmp_path: Path) -> None:
    proc, _, sock = _start_live(tmp_path)
    try:
        res = subprocess.run(
            [sys.executable, "-m", "hydrod", "live", "--socket", str(sock), "--port", "0"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert res.returncode == 3 and "another hydrod live is listening" in res.stderr
        assert "Traceback" not in res.stderr
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    assert proc.returncode == 0 and not sock.exists()


needs_node = pytest.mark.skipif(
    shutil.which("node") is None or not (JS / "node_modules" / "@foxglove").is_dir(),
    reason="needs node and `npm ci` in tests/js (.ci/run does both)",
)


@needs_node
@pytest.mark.slow
def test_a_foxglove_client_receives_the_samples_a_real_tap_feeds_live(tmp_path: Path) -> None:
    """10 s at 10 Hz through RunLogger -> LiveTap -> hydrod live -> FoxgloveClient: at least
    99 % of the samples arrive, and the latency from a sample's log time to its arrival is
    printed (the issue's target: p99 <= 200 ms; asserted loosely, this VM's timing swings)."""
    proc, url, sock = _start_live(tmp_path)
    client = None
    try:
        client = subprocess.Popen(
            ["node", str(JS / "live-client.mjs"), url, "/hydrod/sample", "3"],
            stdout=subprocess.PIPE,
            text=True,
            cwd=JS,
        )
        logger = RunLogger(
            tmp_path / "runs",
            **tuple_logger(["cycle", "y_mm", "e_mm"]),
            metadata={},
            live=LiveTap(sock),
        )
        assert client.stdout is not None
        assert client.stdout.readline().strip() == "subscribed"
        n = 100
        next_t = time.monotonic()
        for k in range(n):
            logger.log_sample(time.time_ns(), [k, 0.01 * k, math.sin(k) if k % 9 else math.nan])
            next_t += 0.1
            time.sleep(max(0.0, next_t - time.monotonic()))
        assert logger.close() is None
        out, _ = client.communicate(timeout=60)
        res = json.loads(out.strip().splitlines()[-1])
        print(f"\nlive view: {res['messages']} of {n} samples, latency ms {res['latency_ms']}")
        assert res["distinct_cycles"] == res["messages"] >= 0.99 * n, res
        assert res["latency_ms"]["p99"] < 1000, res  # loose: the target is 200 ms
        assert read_run(logger.paths).n_samples == n  # the log has them all as well
    finally:
        if client is not None and client.poll() is None:
            client.kill()
        proc.terminate()
        proc.wait(timeout=30)


def test_the_live_unit_has_its_own_sandbox_and_scores_at_most_1_5() -> None:
    """configs/hydrod-live.service: its own (dynamic) user in the daemon's group, loopback-only
    IP, no CAN, exposure <= 1.5 in systemd-analyze (offline); the daemon's own unit keeps
    AF_CAN AF_UNIX (it only connects to this unit's socket)."""
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze is not installed (apt-get install systemd)")
    unit = REPO / "configs" / "hydrod-live.service"
    text = unit.read_text()
    for line in (
        "DynamicUser=yes",
        "Group=hydrod",
        "RuntimeDirectory=hydrod-live",
        "RestrictAddressFamilies=AF_UNIX AF_INET AF_INET6",
        "IPAddressDeny=any",
        "IPAddressAllow=localhost",
        f"--socket {LiveConfig().socket}",
    ):
        assert line in text, line
    daemon_unit = (REPO / "configs" / "hydrod.service").read_text()
    assert "RestrictAddressFamilies=AF_CAN AF_UNIX\n" in daemon_unit
    proc = subprocess.run(
        [tool, "security", "--offline=true", str(unit)], capture_output=True, text=True, timeout=60
    )
    line = next(ln for ln in proc.stdout.splitlines() if "Overall exposure level" in ln)
    assert float(line.split(":", 1)[1].split()[0]) <= 1.5, line

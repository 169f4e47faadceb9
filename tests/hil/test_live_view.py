"""The live view of a running rig, end to end: `hydrod run` (the daemon, its virtual board in
real time) feeds `hydrod live`, and a Foxglove WebSocket client that is not ours (npm
@foxglove/ws-protocol's FoxgloveClient, tests/js/live-client.mjs) watches the sample channel
during a 10 s run (issue 13.4)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from hydrod.logs.read import read_run

REPO = Path(__file__).resolve().parents[2]
JS = REPO / "tests" / "js"
RUN_S = 10.0

pytestmark = [
    pytest.mark.hil,
    pytest.mark.skipif(
        shutil.which("node") is None or not (JS / "node_modules" / "@foxglove").is_dir(),
        reason="needs node and `npm ci` in tests/js (.ci/run does both)",
    ),
]


def _start_live(sock: Path) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "hydrod", "live", "--socket", str(sock), "--port", "0"],
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stderr is not None
    line = proc.stderr.readline()
    assert "serving ws://" in line, line
    return proc, line.split("serving ", 1)[1].split()[0]


def test_a_foxglove_client_watches_a_running_rig_live(tmp_path: Path) -> None:
    """≥ 99 % of the samples the daemon logged while the client was subscribed reach it; the
    latency from a sample's log time to its arrival is printed (target p99 ≤ 200 ms; asserted
    loosely, this VM's timing swings)."""
    sock = tmp_path / "live.sock"
    cfg = tmp_path / "live.yaml"
    cfg.write_text(
        yaml.safe_dump(
            {
                "link": {
                    "kind": "sim",
                    "transport": "serial",
                    "board": {"plant": {"name": "table1"}, "y0_mm": 100.0},
                },
                "reference": {"kind": "square", "amplitude_mm": 20.0, "period_s": 20.0},
                "logging": {"directory": str(tmp_path / "runs"), "json_logs": True},
                "live": {"enabled": True, "socket": str(sock)},
            }
        ),
        encoding="utf-8",
    )
    live, url = _start_live(sock)
    client = daemon = None
    try:
        client = subprocess.Popen(
            ["node", str(JS / "live-client.mjs"), url, "/hydrod/sample", "5"],
            stdout=subprocess.PIPE,
            text=True,
            cwd=JS,
        )
        daemon = subprocess.Popen(
            [sys.executable, "-m", "hydrod", "run", "--config", str(cfg), "--duration", str(RUN_S)],
            stderr=subprocess.PIPE,
            text=True,
        )
        assert client.stdout is not None
        assert client.stdout.readline().strip() == "subscribed"
        subscribed_ns = time.time_ns()
        _, err = daemon.communicate(timeout=RUN_S + 90)
        assert daemon.returncode == 0, err
        out, _ = client.communicate(timeout=60)
    finally:
        for proc in (client, daemon):
            if proc is not None and proc.poll() is None:
                proc.kill()
        live.terminate()
        live.wait(timeout=30)
    res = json.loads(out.strip().splitlines()[-1])
    run = read_run(sorted((tmp_path / "runs").glob("*.mcap")))
    log_ns = run.sample_log_time_ns
    published = int(np.sum(log_ns >= subscribed_ns))
    print(
        f"\nlive view of a {RUN_S:g} s run: {res['messages']} samples received of "
        f"{published} logged while subscribed ({run.n_samples} in all); latency ms "
        f"{res['latency_ms']}"
    )
    assert published >= 0.9 * RUN_S * 10 - 10  # the run was watched for most of its length
    assert res["distinct_cycles"] == res["messages"] >= 0.99 * published, res
    assert res["latency_ms"]["p99"] < 1000, res  # loose: the target is 200 ms

"""Real runs shared by the replay specs (each costs a virtual board process and ~1 s)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from replay_logs import PAPER_CONFIG, daemon_run, fast_sim_config, held_and_reset_run


@pytest.fixture(scope="session")
def paper_run(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """`hydrod run --config <paper config> --duration 5 --log-dir DIR` as a process, on a
    lockstep board at 10x (the shipped config is real time; everything else is as shipped)."""
    tmp = tmp_path_factory.mktemp("paper")
    data = yaml.safe_load(PAPER_CONFIG.read_text(encoding="utf-8"))
    data["link"]["board"]["timing"] = "lockstep"
    data["time_scale"] = 10.0
    data["logging"]["status_line"] = False
    config = tmp / "paper.yaml"
    config.write_text(yaml.safe_dump(data), encoding="utf-8")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "hydrod",
            "run",
            "--config",
            str(config),
            "--duration",
            "5",
            "--log-dir",
            str(tmp / "runs"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    paths = sorted((tmp / "runs").glob("*.mcap"))
    assert len(paths) == 1
    return paths


@pytest.fixture(scope="session")
def rotated_run(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """4 s with isolated missed samples (one, then two in a row), the log rotated every ~8 kB."""
    tmp = tmp_path_factory.mktemp("rotated")
    cfg = fast_sim_config(
        tmp / "runs",
        duration_s=4.0,
        logging={"rotate_bytes": 8192, "flush_interval_s": 0.1},
        faults=[
            {"after_syncs": 8, "fault": {"kind": "drop_replies", "count": 1}},
            {"after_syncs": 16, "fault": {"kind": "drop_replies", "count": 2}},
        ],
    )
    code, paths = daemon_run(cfg)
    assert code == 0 and len(paths) >= 3
    return paths


@pytest.fixture(scope="session")
def held_run(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """hold policy: 4 missed samples fault (budget 3), held 8 cycles, then a reset re-arms."""
    tmp = tmp_path_factory.mktemp("held")
    cfg = fast_sim_config(
        tmp / "runs",
        duration_s=3.0,
        safety={"fault_policy": "hold"},
        faults=[{"after_syncs": 10, "fault": {"kind": "drop_replies", "count": 4}}],
    )
    return held_and_reset_run(cfg)

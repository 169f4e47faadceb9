"""A rig installs the base only: the daemon runs without the `sim` and `report` extras.

The base install (`pip install .`) leaves out numba (llvmlite is most of its size) and
matplotlib; these specs run hydrod in a child process where those imports fail, as in such an
install, and check that every command still starts, the hydraulic plant falls back to its
plain-Python kernel (same numbers) with a warning naming the extra, and `hydrod report` still
prints its summary. README "Install" has the measured sizes of each install.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
import yaml

from hydrod.commands.report import MATPLOTLIB_MISSING_HINT
from sim_target.plants import hydraulic_kernel as kernel
from sim_target.plants.hydraulic import HydraulicPlant

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
#: what a rig install lacks, and the extra that brings each
EXTRAS = {"numba": "sim", "matplotlib": "report"}


def _requirement_names(reqs: list[str]) -> set[str]:
    names = set()
    for r in reqs:
        name = r.split(";")[0]
        for sep in "<>=!~ [":
            name = name.split(sep)[0]
        names.add(name.strip().lower())
    return names


def test_the_base_install_has_no_simulator_figure_or_test_dependencies() -> None:
    base = _requirement_names(PYPROJECT["project"]["dependencies"])
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert not base & {"numba", "llvmlite", "matplotlib", "cantools", "pytest", "ruff", "mypy"}
    for module, extra in EXTRAS.items():
        assert module in _requirement_names(extras[extra])
    # CI installs `.[test]`: it must pull every extra, so the tests see a complete install.
    test = extras["test"]
    assert any(
        r.replace(" ", "").startswith("hydrod[") and all(e in r for e in EXTRAS.values())
        for r in test
    ), test
    assert {"cantools", "pytest", "hypothesis", "ruff", "mypy"} <= _requirement_names(test)


def test_the_hints_name_the_extras_that_bring_the_missing_module() -> None:
    assert f"pip install 'hydrod[{EXTRAS['numba']}]'" in kernel.NUMBA_MISSING_HINT
    assert f"pip install 'hydrod[{EXTRAS['matplotlib']}]'" in MATPLOTLIB_MISSING_HINT


def test_the_plain_python_kernel_gives_the_compiled_kernels_numbers() -> None:
    """The fallback is the function numba compiles, so a rig's simulation is the same one:
    bit for bit over 10 s of random valve commands."""
    plant = HydraulicPlant.from_config({"mass": "15kg"})
    prm = plant.params.kernel_vector()
    compiled = plain = plant.initial_state(100.0).as_array()
    rng = np.random.default_rng(3)
    for _ in range(100):
        w = float(rng.uniform(-4.0, 4.0))
        compiled = kernel.advance(compiled, w, 1000, 1e-4, prm)
        plain = kernel._advance_py(plain, w, 1000, 1e-4, prm)
    assert np.array_equal(compiled, plain)
    assert compiled[kernel.S_X_M] != pytest.approx(0.1)  # the rod moved


def _without(tmp_path: Path, *modules: str) -> dict[str, str]:
    """An environment whose Python processes (and their children) cannot import `modules`."""
    blocker = tmp_path / "blocker"
    blocker.mkdir()
    (blocker / "sitecustomize.py").write_text(
        "import sys\n"
        f"for _name in {list(modules)!r}:\n"
        "    sys.modules[_name] = None  # import raises ImportError, as if not installed\n",
        encoding="utf-8",
    )
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(blocker), str(ROOT), env.get("PYTHONPATH", "")])
    return env


def _hydrod(
    env: dict[str, str], *args: str, cwd: Path, timeout_s: float = 120.0
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hydrod", *args],
        env=env,
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )


def test_the_blocker_really_blocks(tmp_path: Path) -> None:
    env = _without(tmp_path, "numba", "matplotlib")
    proc = subprocess.run(
        [sys.executable, "-c", "import numba"], env=env, capture_output=True, text=True, check=False
    )
    assert proc.returncode != 0 and "import of numba halted" in proc.stderr


@pytest.mark.slow
def test_a_rig_install_runs_the_hydraulic_plant_and_says_how_to_speed_it_up(tmp_path: Path) -> None:
    """`hydrod run` on a hydraulic sim config without numba: the board process warns (passed
    on to the daemon's log as `board_warning`, naming `hydrod[sim]`), and the run completes."""
    cfg = yaml.safe_load((ROOT / "configs" / "sim-15kg.yaml").read_text(encoding="utf-8"))
    # Lockstep with a generous reply timeout: the check is the fallback, not this VM's speed.
    cfg["link"]["board"]["timing"] = "lockstep"
    cfg["link"]["sample_timeout_s"] = 0.09
    cfg["logging"] = {"directory": str(tmp_path / "runs"), "json_logs": True, "status_line": False}
    path = tmp_path / "sim-15kg-lockstep.yaml"
    path.write_text(yaml.safe_dump(cfg), encoding="utf-8")
    env = _without(tmp_path, "numba", "matplotlib")
    proc = _hydrod(env, "run", "--config", str(path), "--duration", "2", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    records = [json.loads(line) for line in proc.stderr.splitlines() if line.startswith("{")]
    warnings = [r for r in records if r.get("event") == "board_warning"]
    assert [w["board_event"] for w in warnings] == ["numba_missing"], proc.stderr
    assert "pip install 'hydrod[sim]'" in warnings[0]["detail"]
    finished = [r for r in records if r.get("event") == "finished"]
    assert finished and finished[0]["cycles"] == 20 and finished[0]["fault"] is None

    # The same log, read by `hydrod report` without matplotlib: the summary, and a note.
    logs = sorted((tmp_path / "runs").glob("*.mcap"))
    report = _hydrod(env, "report", str(logs[0]), cwd=tmp_path)
    assert report.returncode == 0, report.stderr
    assert "RMS error" in report.stdout
    assert "pip install 'hydrod[report]'" in report.stderr and "Traceback" not in report.stderr
    assert not list(tmp_path.rglob("*.png"))
    quiet = _hydrod(env, "report", "--no-figures", str(logs[0]), cwd=tmp_path)
    assert quiet.returncode == 0 and "matplotlib" not in quiet.stderr


def test_every_command_starts_without_the_extras(tmp_path: Path) -> None:
    """The CLI imports every command module to build its parser: none may need an extra."""
    env = _without(tmp_path, "numba", "matplotlib")
    proc = _hydrod(env, "--help", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    for command in ("run", "demo", "identify", "report", "replay", "sim", "check-config"):
        assert command in proc.stdout

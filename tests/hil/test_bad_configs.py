"""Broken configs: `hydrod run`, `hydrod check-config` and `hydrod sim` refuse them by name.

Each row breaks one field of a config that is otherwise valid (the first test shows the base
passes), so the refusal is caused by that field alone. The specification, for every row:
exit 2 (every command: invalid config, as their --help says), a stderr message that names
the field path and the offending value, no traceback, and no board contact or log written.
"""

from __future__ import annotations

import subprocess
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from harness import DELETE, Rig, deep_merge, hydrod_argv, load_yaml, rig_at, write_yaml

EXIT_RUN_CONFIG = 2  # `hydrod run --help`: 2 invalid config
EXIT_CHECK_INVALID = 2  # `hydrod check-config --help`: 2 with the errors
EXIT_SIM_CONFIG = 2  # sim_target.process: 2 bad config

# (id, overrides on the valid base, strings stderr must contain: the field path and the value)
BROKEN: list[tuple[str, dict[str, Any], tuple[str, ...]]] = [
    ("node id out of range", {"link": {"node_id": 300}}, ("link.node_id", "300", "127")),
    ("unknown key", {"controller": {"modee": "both"}}, ("controller.modee", "unknown key")),
    ("unknown link kind", {"link": {"kind": "usb"}}, ("link.kind", "'usb'")),
    ("negative period", {"period_s": -0.1}, ("period_s", "-0.1")),
    ("period not a number", {"period_s": "fast"}, ("period_s", "'fast'")),
    ("link missing", {"link": DELETE}, ("link", "missing")),
    ("empty interface", {"link": {"interface": ""}}, ("link.interface", "''")),
    (
        "sample timeout beyond the period",
        {"link": {"sample_timeout_s": 0.2}},
        ("link.sample_timeout_s", "0.2"),
    ),
    (
        "soft limits reversed",
        {"safety": {"position_min_mm": 150.0, "position_max_mm": 100.0}},
        ("safety", "position_min_mm", "150.0"),
    ),
    (
        "valve clamp beyond the DAC",
        {"safety": {"max_valve_volts": 12}},
        ("safety.max_valve_volts", "12"),
    ),
    (
        "unknown reference kind",
        {"reference": {"kind": "triangle"}},
        ("reference.kind", "'triangle'"),
    ),
    ("unknown controller mode", {"controller": {"mode": "fuzzy"}}, ("controller.mode", "'fuzzy'")),
    (
        "adaptation gain outside (0, 2)",
        {"controller": {"adaptation": {"gain_a": 2.5}}},
        ("controller.adaptation.gain_a", "2.5"),
    ),
    (
        "nominal model without the integrator",
        {"controller": {"nominal": {"a1": 1.5}}},
        ("controller.nominal", "a1+a2"),
    ),
    ("a misspelt key", {"perod_s": 0.1}, ("perod_s", "did you mean 'period_s'?")),
    (
        "a reference the soft limits cannot hold",
        {"reference": {"amplitude_mm": 5000.0}},
        ("reference", "5000", "soft limits [25, 175] mm"),
    ),
    (
        "a soft limit closer to its end stop than one period at top speed",
        {"safety": {"position_min_mm": 5.0}},
        ("safety.position_min_mm", "5.0", "safety.max_speed_mm_s"),
    ),
    (
        "flush interval > 1 s (kill -9 would lose more)",
        {"logging": {"flush_interval_s": 5}},
        ("logging.flush_interval_s", "5"),
    ),
    (
        "SCHED_FIFO priority > 99",
        {"scheduling": {"fifo_priority": 120}},
        ("scheduling.fifo_priority", "120"),
    ),
    ("time_scale on a real bus", {"time_scale": 10}, ("time_scale", "10")),
    (
        "board on a group that leaves the host",
        {"sim": {"transport": {"channel": "ff02::1"}}},
        ("sim.transport", "ff02::1"),
    ),
    ("unknown plant", {"sim": {"plant": {"name": "nope"}}}, ("sim.plant.name", "'nope'")),
    (
        "watchdog shorter than 1.5 periods",
        {"sim": {"command_timeout_ms": 50}},
        ("sim.command_timeout_ms", "50"),
    ),
]

# The `sim:` section's own rows, for `hydrod sim` (the board process reads only `sim:`).
BROKEN_SIM = [row for row in BROKEN if row[2][0].startswith("sim.")]


@dataclass(frozen=True)
class Outcome:
    returncode: int
    stdout: str
    stderr: str
    log_dir: Path


def _run(argv: list[str], log_dir: Path) -> Outcome:
    proc = subprocess.run(
        argv, capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL
    )
    return Outcome(proc.returncode, proc.stdout, proc.stderr, log_dir)


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, str], Outcome]:
    """Every (command, row) run once, a few processes at a time: each is a Python start-up
    (~0.6 s), and 40-odd of them one after another would dominate the suite's wall time."""
    root = tmp_path_factory.mktemp("broken")
    with rig_at(root) as rig:
        base = load_yaml(rig.config())
    jobs: dict[tuple[str, str], tuple[list[str], Path]] = {}
    for i, (row_id, overrides, _) in enumerate(BROKEN):
        path = write_yaml(root / f"row{i}.yaml", deep_merge(base, overrides))
        logs = root / f"runs{i}"
        jobs["check-config", row_id] = (hydrod_argv("check-config", str(path)), logs)
        jobs["run", row_id] = (
            hydrod_argv("run", "--config", str(path), "--duration", "1", "--log-dir", str(logs)),
            logs,
        )
        if (row_id, overrides, _) in BROKEN_SIM:
            jobs["sim", row_id] = (hydrod_argv("sim", "--config", str(path)), logs)
    with ThreadPoolExecutor(max_workers=4) as pool:
        futures = {key: pool.submit(_run, argv, logs) for key, (argv, logs) in jobs.items()}
        return {key: f.result() for key, f in futures.items()}


def _assert_names(stderr: str, needles: tuple[str, ...]) -> None:
    assert "Traceback" not in stderr, stderr
    for needle in needles:
        assert needle in stderr, f"{needle!r} not in stderr:\n{stderr}"


def test_the_base_config_is_valid(rig: Rig) -> None:
    """The rows' common base passes check-config, so each row fails for its own field."""
    proc = rig.cli("check-config", str(rig.config()))
    assert proc.returncode == 0, proc.stderr
    assert "link:" in proc.stdout and "udp_multicast" in proc.stdout


@pytest.mark.parametrize(
    ("row_id", "needles"), [(r[0], r[2]) for r in BROKEN], ids=[r[0] for r in BROKEN]
)
def test_check_config_refuses_naming_the_field(
    outcomes: dict[tuple[str, str], Outcome], row_id: str, needles: tuple[str, ...]
) -> None:
    """`hydrod check-config FILE`: exit 2, the field path and value on stderr, nothing on
    stdout (no half-resolved config printed)."""
    out = outcomes["check-config", row_id]
    assert out.returncode == EXIT_CHECK_INVALID, out.stderr
    _assert_names(out.stderr, needles)
    assert out.stdout == ""


@pytest.mark.parametrize(
    ("row_id", "needles"), [(r[0], r[2]) for r in BROKEN], ids=[r[0] for r in BROKEN]
)
def test_run_refuses_naming_the_field_before_touching_the_board(
    outcomes: dict[tuple[str, str], Outcome], row_id: str, needles: tuple[str, ...]
) -> None:
    """`hydrod run --config FILE`: exit 2, the field named, no run log written (the board
    was never contacted, so the valve was never commanded)."""
    out = outcomes["run", row_id]
    assert out.returncode == EXIT_RUN_CONFIG, out.stderr
    _assert_names(out.stderr, needles)
    assert not out.log_dir.exists() or not any(out.log_dir.iterdir())


@pytest.mark.parametrize(
    ("row_id", "needles"), [(r[0], r[2]) for r in BROKEN_SIM], ids=[r[0] for r in BROKEN_SIM]
)
def test_sim_refuses_naming_the_field(
    outcomes: dict[tuple[str, str], Outcome], row_id: str, needles: tuple[str, ...]
) -> None:
    """`hydrod sim --config FILE` with a broken `sim:` section: exit 2, the field named, and
    it never logs `board_ready`."""
    out = outcomes["sim", row_id]
    assert out.returncode == EXIT_SIM_CONFIG, out.stderr
    _assert_names(out.stderr, needles)
    assert "board_ready" not in out.stderr


@pytest.mark.parametrize(
    ("text", "needles"),
    [
        ("link: {kind: can\nperiod_s: 0.1\n", ("YAML", "line")),
        ("- just\n- a list\n", ("(top level)", "mapping")),
        (
            "period_s: 0.1\nlink: {kind: can}\nperiod_s: 0.2\n",
            ("duplicate key 'period_s' at line 3 (first at line 1)",),
        ),
        ("link: &l {kind: can, bus_kwargs: {a: *l}}\n", ("recursive alias",)),
    ],
    ids=["YAML syntax error", "not a mapping", "duplicate key", "recursive alias"],
)
def test_unparseable_files_are_refused_with_the_place(
    rig: Rig, text: str, needles: tuple[str, ...]
) -> None:
    """A file that is not a YAML mapping: both commands refuse, saying where or what."""
    path = rig.raw_config(text, name="garbage.yaml")
    check = rig.cli("check-config", str(path))
    run = rig.cli("run", "--config", str(path), "--log-dir", str(rig.log_dir))
    assert check.returncode == EXIT_CHECK_INVALID and run.returncode == EXIT_RUN_CONFIG
    for proc in (check, run):
        _assert_names(proc.stderr, needles)


def test_missing_file_and_bad_duration_are_named(rig: Rig) -> None:
    """A config path that does not exist is named; `--duration 0` is refused by name."""
    missing = rig.workdir / "no-such.yaml"
    run = rig.cli("run", "--config", str(missing))
    assert run.returncode == EXIT_RUN_CONFIG
    _assert_names(run.stderr, (str(missing),))
    check = rig.cli("check-config", str(missing))
    assert check.returncode == EXIT_CHECK_INVALID
    _assert_names(check.stderr, (str(missing),))
    dur = rig.cli("run", "--config", str(rig.config()), "--duration", "0")
    assert dur.returncode == EXIT_RUN_CONFIG
    _assert_names(dur.stderr, ("--duration",))

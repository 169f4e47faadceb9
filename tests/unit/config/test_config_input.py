"""Input that cannot crash a config reader: every file hydrod or its virtual board is given
ends in a config or in exit 2 with a message naming the problem, never a traceback, in
bounded time and memory.

The attack files (non-UTF-8, binary, nesting 20,000 deep, a "billion laughs" document,
duplicate keys, a recursive alias, a file too big to be a config) go through the real
commands (`hydrod check-config`, `hydrod run`, `hydrod sim`) as processes with an address-space
and CPU limit; a hypothesis fuzz runs YAML documents, mutated shipped configs and random bytes
through the loaders in-process, bounded by tracemalloc and a deadline.
"""

from __future__ import annotations

import resource
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hydrod.config import load_checked
from hydrod.config_io import MAX_DEPTH, ConfigError
from sim_target.config import SimConfigError, load_sim_config

REPO = Path(__file__).resolve().parents[3]
SHIPPED = sorted((REPO / "configs").rglob("*.yaml"))

#: address space and CPU for one command (a Python start-up with hydrod's imports takes
#: ~180 MB of address space and ~1 s of CPU on this machine; a billion laughs took 11 GB and
#: minutes before the limits)
LIMIT_AS_BYTES = 1 << 30
LIMIT_CPU_S = 30


def billion_laughs() -> str:
    lines = ["a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 10)]
    lines.append("link: {kind: can, bus_kwargs: *a9}")  # 9**10 values if expanded
    return "\n".join(lines) + "\n"


ATTACKS: dict[str, tuple[bytes, str]] = {
    "not UTF-8": (b"link: {kind: can}\n# caf\xe9\n", "not UTF-8 text: byte 0xe9 at offset 23"),
    "binary": (b"\x7fELF\x02\x01\x01\x00" + bytes(range(256)), "binary data (a NUL byte"),
    "nested 20,000 deep": (
        ("link: " + "[" * 20_000 + "]" * 20_000 + "\n").encode(),
        f"nesting deeper than {MAX_DEPTH} levels",
    ),
    "nested mappings 20,000 deep": (
        ("link: " + "{a: " * 20_000 + "1" + "}" * 20_000 + "\n").encode(),
        f"nesting deeper than {MAX_DEPTH} levels",
    ),
    "billion laughs": (billion_laughs().encode(), "the document expands to more than"),
    "duplicate keys": (
        b"link: {kind: can}\nperiod_s: 0.1\nsafety: {}\nperiod_s: 0.2\n",
        "duplicate key 'period_s' at line 4 (first at line 2)",
    ),
    "duplicate keys in a section": (
        b"link:\n  kind: can\n  node_id: 2\n  node_id: 3\n",
        "duplicate key 'node_id' at line 4 (first at line 3)",
    ),
    "recursive alias": (b"link: &a {kind: can, bus_kwargs: *a}\n", "a recursive alias"),
    "too big": (b"# " + b"x" * (2 << 20) + b"\n", "larger than 1024 KiB"),
    "empty": (b"", "link: (absent) — required field is missing"),
    "a list": (b"- link\n", "must be a mapping of config keys"),
    "a scalar": (b"42\n", "must be a mapping of config keys"),
    "tabs and control characters": (b"link:\t{kind: can}\x07\n", "YAML syntax error"),
}


def _limits() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (LIMIT_AS_BYTES, LIMIT_AS_BYTES))
    resource.setrlimit(resource.RLIMIT_CPU, (LIMIT_CPU_S, LIMIT_CPU_S))


def _hydrod(*args: str) -> tuple[subprocess.CompletedProcess[str], float]:
    start = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "hydrod", *args],
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
        preexec_fn=_limits,
    )
    return proc, time.monotonic() - start


@pytest.fixture(scope="module")
def attack_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("attacks")
    files = {}
    for i, (name, (content, _)) in enumerate(ATTACKS.items()):
        path = root / f"attack{i}.yaml"
        path.write_bytes(content)
        files[name] = path
    return files


COMMANDS: dict[str, Callable[[Path], list[str]]] = {
    "check-config": lambda p: ["check-config", str(p)],
    "run": lambda p: ["run", "--config", str(p), "--duration", "1"],
    "sim": lambda p: ["sim", "--config", str(p)],
}


@pytest.fixture(scope="module")
def outcomes(
    attack_files: dict[str, Path],
) -> dict[tuple[str, str], tuple[subprocess.CompletedProcess[str], float]]:
    """Every (attack, command) run once, a few processes at a time (each is a Python
    start-up: one after another they would dominate the suite's time)."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=4) as pool:
        futures = {
            (attack, command): pool.submit(_hydrod, *argv(path))
            for attack, path in attack_files.items()
            for command, argv in COMMANDS.items()
            if command == "check-config" or attack in EVERY_COMMAND
        }
        return {key: f.result() for key, f in futures.items()}


#: through every command; the rest through check-config (the commands share one loader, whose
#: every case the in-process spec below runs)
EVERY_COMMAND = (
    "not UTF-8",
    "binary",
    "nested 20,000 deep",
    "billion laughs",
    "duplicate keys",
    "a list",
)
CASES = [
    (a, c)
    for a in ATTACKS
    for c in COMMANDS
    if a != "empty" and (c == "check-config" or a in EVERY_COMMAND)
]


@pytest.mark.parametrize(("attack", "command"), CASES)
def test_every_command_refuses_a_hostile_file_by_name(
    attack: str,
    command: str,
    attack_files: dict[str, Path],
    outcomes: dict[tuple[str, str], tuple[subprocess.CompletedProcess[str], float]],
) -> None:
    """Exit 2, the problem named (with the file), no traceback, within the CPU and memory
    limits (a MemoryError or SIGXCPU would show as another exit status)."""
    proc, _ = outcomes[attack, command]
    _, needle = ATTACKS[attack]
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-2000:]
    if command == "sim" and needle.startswith("link:"):
        needle = "no `sim:` section"
    assert needle in proc.stderr, proc.stderr[-2000:]
    assert str(attack_files[attack]) in proc.stderr
    assert "board_ready" not in proc.stderr


def test_a_billion_laughs_costs_no_more_than_any_bad_file(
    outcomes: dict[tuple[str, str], tuple[subprocess.CompletedProcess[str], float]],
) -> None:
    """Refused before anything is expanded: about the time of a start-up, as for a file that
    is a list (the formatter once stringified the whole expansion: 49 s of CPU and 3.1 GB)."""
    for command in COMMANDS:
        laughs_s, plain_s = outcomes["billion laughs", command][1], outcomes["a list", command][1]
        assert laughs_s < plain_s + 5.0, (command, laughs_s, plain_s)


@pytest.mark.parametrize("attack", list(ATTACKS))
def test_the_loaders_raise_only_config_errors(attack: str, attack_files: dict[str, Path]) -> None:
    """In-process: hydrod's and the board's loaders raise their ConfigError, with the message
    naming the problem, and nothing else."""
    _, needle = ATTACKS[attack]
    with pytest.raises(ConfigError) as info:
        load_checked(attack_files[attack])
    assert needle in str(info.value)
    with pytest.raises(SimConfigError):
        load_sim_config(attack_files[attack])


# ---- fuzz ------------------------------------------------------------------------------------

KEYS = [
    "link",
    "kind",
    "can",
    "serial",
    "sim",
    "board",
    "plant",
    "name",
    "mass",
    "mass_kg",
    "period_s",
    "controller",
    "nominal",
    "a1",
    "b0",
    "pid",
    "kp_v_per_mm",
    "reference",
    "amplitude_mm",
    "safety",
    "position_min_mm",
    "calibration",
    "adc_bits",
    "transport",
    "faults",
    "fault",
    "y0_mm",
    "table1",
    "hydraulic",
    "square",
    "file",
    "path",
    "rest_guard",
    "hold_counts",
    "logging",
    "x",
    "",
]

scalars = (
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.sampled_from(KEYS)
    | st.text(max_size=20)
)
documents = st.recursive(
    scalars,
    lambda inner: (
        st.lists(inner, max_size=5)
        | st.dictionaries(st.sampled_from(KEYS) | st.text(max_size=8), inner, max_size=6)
    ),
    max_leaves=40,
)
MEMORY_BOUND_BYTES = 64 << 20


def _bounded(load: Callable[[Path], Any], path: Path) -> None:
    """One load: a config or a ConfigError, nothing else, within the memory bound."""
    tracemalloc.start()
    try:
        load(path)
    except ConfigError as exc:
        assert exc.errors and all(isinstance(e, str) and e for e in exc.errors)
        assert "Traceback" not in str(exc)
    finally:
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert peak < MEMORY_BOUND_BYTES, peak


def _load_sim(path: Path) -> Any:
    return load_sim_config(path)


FUZZ = settings(
    max_examples=150,
    deadline=5000,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@FUZZ
@given(doc=documents)
def test_fuzz_yaml_documents(doc: Any, tmp_path: Path) -> None:
    """Random YAML documents built from the config's own vocabulary."""
    path = tmp_path / "fuzz.yaml"
    path.write_text(yaml.safe_dump(doc, allow_unicode=True))
    _bounded(load_checked, path)
    _bounded(_load_sim, path)


@FUZZ
@given(
    doc=documents,
    where=st.sampled_from(["link", "sim", "controller", "reference", "safety", "calibration"]),
)
def test_fuzz_sections_of_a_valid_config(doc: Any, where: str, tmp_path: Path) -> None:
    """A shipped config with one section replaced by a random document."""
    base = yaml.safe_load((REPO / "configs" / "sim-udp-table1-15kg.yaml").read_text())
    base[where] = doc
    path = tmp_path / "fuzz.yaml"
    path.write_text(yaml.safe_dump(base, allow_unicode=True))
    _bounded(load_checked, path)
    _bounded(_load_sim, path)


@FUZZ
@given(source=st.sampled_from(SHIPPED), data=st.data())
def test_fuzz_mutated_shipped_configs(source: Path, data: st.DataObject, tmp_path: Path) -> None:
    """Bytes of a shipped config inserted, deleted or overwritten (YAML syntax, encodings,
    aliases and all)."""
    content = bytearray(source.read_bytes())
    for _ in range(data.draw(st.integers(1, 8))):
        at = data.draw(st.integers(0, len(content)))
        op = data.draw(st.sampled_from(["insert", "delete", "replace"]))
        byte = data.draw(st.sampled_from([*b"&*:{}[]-#!|>'\"\n\t \x00\xff", *range(256)]))
        if op == "insert":
            content[at:at] = bytes([byte])
        elif content:
            at = min(at, len(content) - 1)
            if op == "delete":
                del content[at]
            else:
                content[at] = byte
    path = tmp_path / "fuzz.yaml"
    path.write_bytes(bytes(content))
    _bounded(load_checked, path)
    _bounded(_load_sim, path)


@FUZZ
@given(content=st.binary(max_size=400))
def test_fuzz_random_bytes(content: bytes, tmp_path: Path) -> None:
    path = tmp_path / "fuzz.yaml"
    path.write_bytes(content)
    _bounded(load_checked, path)
    _bounded(_load_sim, path)


@pytest.mark.parametrize("seed", range(4))
def test_fuzz_through_the_command_line(seed: int, tmp_path: Path) -> None:
    """A few fuzzed documents through `hydrod check-config` as a process: exit 0 or 2, never
    a traceback."""
    import random

    rng = random.Random(seed)
    content = bytearray(rng.choice(SHIPPED).read_bytes())
    for _ in range(rng.randrange(1, 12)):
        at = rng.randrange(len(content))
        content[at] = (
            rng.choice(b"&*:{}[]-#!\n\t \xff") if rng.random() < 0.7 else rng.randrange(256)
        )
    path = tmp_path / "fuzz.yaml"
    path.write_bytes(bytes(content))
    proc, _ = _hydrod("check-config", str(path))
    assert proc.returncode in (0, 2), proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr

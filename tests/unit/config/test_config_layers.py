"""Layered configs: `--config base.yaml --config fragment.yaml` for every command that reads a
config; later files override earlier ones key by key, check-config shows the merged result,
and an error names the file (and line) its value came from."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from hydrod.cli import main as cli_main
from hydrod.config import ConfigError, load_config
from hydrod.config_io import merge

REPO = Path(__file__).resolve().parents[3]
BASE = REPO / "configs" / "sim-table1-15kg.yaml"


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def test_merge_is_key_by_key_for_mappings_and_replaces_anything_else() -> None:
    base = {"a": {"x": 1, "y": {"p": 1, "q": 2}}, "l": [1, 2], "s": 1}
    over = {"a": {"y": {"q": 3}, "z": 4}, "l": [9], "s": {"now": "a section"}}
    assert merge(base, over) == {
        "a": {"x": 1, "y": {"p": 1, "q": 3}, "z": 4},
        "l": [9],
        "s": {"now": "a section"},
    }
    assert base == {"a": {"x": 1, "y": {"p": 1, "q": 2}}, "l": [1, 2], "s": 1}  # unchanged


def test_a_fragment_overrides_only_the_keys_it_gives(tmp_path: Path) -> None:
    frag = write(
        tmp_path / "frag.yaml",
        "controller:\n  nominal: {a1: 1.97, a2: -0.97, b0: 0.25, b1: 0.005}\n"
        "  friction: {f_s_pos_volts: 1.2}\n",
    )
    cfg = load_config([BASE, frag])
    base = load_config(BASE)
    assert (cfg.controller.nominal.a1, cfg.controller.nominal.b0) == (1.97, 0.25)
    assert cfg.controller.friction.f_s_pos_volts == 1.2
    assert cfg.controller.friction.f_s_neg_volts == base.controller.friction.f_s_neg_volts
    assert cfg.controller.initial_relative_error == base.controller.initial_relative_error
    assert cfg.link == base.link and cfg.reference == base.reference


def test_the_later_file_wins_and_the_order_matters(tmp_path: Path) -> None:
    a = write(tmp_path / "a.yaml", "link: {kind: can}\nperiod_s: 0.05\n")
    b = write(tmp_path / "b.yaml", "period_s: 0.1\n")
    assert load_config([a, b]).period_s == 0.1
    assert load_config([b, a]).period_s == 0.05


def test_an_error_names_the_file_and_line_of_the_value(tmp_path: Path) -> None:
    frag = write(tmp_path / "frag.yaml", "# identified\ncontroller:\n  pid: {kp_v_per_mm: -2}\n")
    with pytest.raises(ConfigError) as info:
        load_config([BASE, frag])
    assert info.value.source == f"{BASE} + {frag}"
    assert info.value.errors == [f"controller.pid.kp_v_per_mm: -2 — must be >= 0 ({frag}, line 3)"]


def test_a_fragment_alone_is_no_config(tmp_path: Path) -> None:
    frag = write(tmp_path / "frag.yaml", "controller: {mode: pid}\n")
    with pytest.raises(ConfigError, match=r"link: \(absent\) — required field is missing"):
        load_config(frag)


def test_check_config_shows_the_merged_result(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    frag = write(tmp_path / "frag.yaml", "controller: {mode: pid}\nreference: {amplitude_mm: 5}\n")
    for argv in (
        ["check-config", str(BASE), str(frag)],
        ["check-config", "--config", str(BASE), "--config", str(frag)],
    ):
        assert cli_main([*argv, "--json"]) == 0
        merged = json.loads(capsys.readouterr().out)
        assert merged["controller"]["mode"] == "pid"
        assert merged["reference"] == {
            **merged["reference"],
            "kind": "square",
            "amplitude_mm": 5.0,
            "period_s": 20.0,
        }


@pytest.mark.parametrize(
    "command",
    [
        ["run", "--duration", "1"],
        ["identify", "--in-process"],
        ["sim"],
    ],
)
def test_every_command_reads_layered_configs(command: list[str], tmp_path: Path) -> None:
    """run, identify and sim take --config more than once: the second file's bad value is
    refused, named with its file (so the first was not silently dropped: alone it is valid)."""
    bad = write(tmp_path / "bad.yaml", "period_s: -1\nsim: {board_id: -1}\n")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "hydrod",
            command[0],
            "--config",
            str(BASE),
            "--config",
            str(bad),
            *command[1:],
        ],
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 2, proc.stderr
    needle = (
        "sim.board_id: -1 — must be >= 0" if command[0] == "sim" else "period_s: -1 — must be > 0"
    )
    assert f"{needle} ({bad}, line" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_layered_sim_section_overrides_the_board_key_by_key(tmp_path: Path) -> None:
    from sim_target.config import load_sim_config

    udp = REPO / "configs" / "sim-udp-table1-15kg.yaml"
    over = write(tmp_path / "over.yaml", "sim: {y0_mm: 60.0}\n")
    board = load_sim_config([udp, over])
    assert board.y0_mm == 60.0
    assert board.plant.name == "table1" and board.transport.kind == "can"


def test_identify_fragment_layers_onto_the_config_it_came_from(tmp_path: Path) -> None:
    """What `hydrod identify --out` writes is a layer: base + fragment is a valid config whose
    controller takes the fragment's values."""
    frag = {
        "controller": {
            "nominal": {"a1": 1.968, "a2": -0.968, "b0": 0.2181, "b1": 0.0052},
            "friction": {
                "f_s_pos_volts": 1.01,
                "f_s_neg_volts": 0.61,
                "f_c_pos_volts": 0.49,
                "f_c_neg_volts": 0.31,
            },
        }
    }
    path = write(tmp_path / "frag.yaml", yaml.safe_dump(frag))
    cfg = load_config([BASE, path])
    assert cfg.controller.nominal.b0 == 0.2181
    assert cfg.controller.friction.f_c_neg_volts == 0.31

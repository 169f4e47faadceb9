"""SimConfig: defaults, the `sim:` section loader, and errors that name field, value and reason."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from firmware_protocol.scaling import Calibration
from sim_target.config import (
    CanTransport,
    SimConfig,
    SimConfigError,
    load_sim_config,
    parse_sim_config,
)

REPO = Path(__file__).resolve().parents[3]

BASE: dict[str, Any] = {
    "transport": {"kind": "can", "interface": "udp_multicast", "channel": "ff11::1:3"},
    "plant": {"name": "table1"},
}


def test_defaults_follow_the_protocol_and_the_paper() -> None:
    """Real time at 10 Hz, the protocol's 300 ms watchdog, the table1 plant with its own
    default load (15 kg: no `mass` key unless the file gives one), firmware_protocol's
    calibration itself."""
    cfg = parse_sim_config(BASE)
    assert cfg.timing == "realtime"
    assert cfg.sample_period_s == 0.1
    assert cfg.command_timeout_ms == 300
    assert cfg.plant.mass is None and "mass" not in cfg.plant.mapping()
    assert cfg.plant.build().params.mass_kg == 15.0
    assert cfg.calibration == Calibration()
    assert cfg.transport.kind == "can" and cfg.transport.node_id == 1
    assert parse_sim_config({"transport": BASE["transport"]}).plant.name == "table1"


def test_mass_kg_of_plants_md_works_and_a_bad_one_is_named() -> None:
    """PLANTS.md: the hydraulic plant takes `mass_kg` instead of a preset; a bad value is
    refused at plant.mass_kg; `mass` must be a preset name (both listed), never a class name
    in the message."""
    cfg = parse_sim_config({**BASE, "plant": {"name": "hydraulic", "mass_kg": 7.5}})
    assert cfg.plant.build().params.mass_kg == 7.5
    assert cfg.model_dump()["plant"] == {"name": "hydraulic", "mass_kg": 7.5}
    for plant, field, needles in (
        ({"name": "hydraulic", "mass_kg": -3}, "plant.mass_kg: -3 — ", ("> 0",)),
        ({"name": "hydraulic", "mass": -3}, "plant.mass: -3 — ", ("'15kg'", "'1.5kg'")),
        ({"name": "table1", "mass": -3}, "plant.mass: -3 — ", ("'15kg'", "'1.5kg'")),
        ({"name": "hydraulic", "mass": "3kg"}, "plant.mass: '3kg' — ", ("15kg", "1.5kg")),
        ({"name": "table1", "mass": "3kg"}, "plant.mass: '3kg' — ", ("15kg", "1.5kg")),
        ({"name": "hydraulic", "mass": "15kg", "mass_kg": 3}, "plant: ", ("not both",)),
    ):
        with pytest.raises(SimConfigError) as info:
            parse_sim_config({**BASE, "plant": plant})
        [line] = info.value.errors
        assert line.startswith(field) and all(n in line for n in needles), line
        assert "Params" not in line and "PlantConfig" not in line, line


def test_plant_mapping_passes_every_key_but_the_name() -> None:
    cfg = parse_sim_config({**BASE, "plant": {"name": "table1", "mass": "1.5kg", "stroke_mm": 150}})
    assert cfg.plant.mapping() == {"mass": "1.5kg", "stroke_mm": 150}


def test_loader_takes_the_sim_section_of_a_daemon_config(tmp_path: Path) -> None:
    path = tmp_path / "hydrod.yaml"
    path.write_text(yaml.safe_dump({"daemon": {"anything": 1}, "sim": {**BASE, "board_id": 9}}))
    assert load_sim_config(path).board_id == 9


def test_loader_takes_a_whole_file_as_a_sim_config(tmp_path: Path) -> None:
    path = tmp_path / "sim.yaml"
    path.write_text(yaml.safe_dump({**BASE, "timing": "lockstep"}))
    assert load_sim_config(path).timing == "lockstep"


def test_errors_in_the_sim_section_carry_the_section_prefix(tmp_path: Path) -> None:
    path = tmp_path / "hydrod.yaml"
    path.write_text(yaml.safe_dump({"sim": {**BASE, "board_id": -1}}))
    with pytest.raises(SimConfigError, match=r"sim\.board_id: -1 — must be >= 0"):
        load_sim_config(path)


def test_a_daemon_config_without_a_sim_section_says_what_to_do(tmp_path: Path) -> None:
    """A `link.kind: sim` daemon config starts its own board under `hydrod run`; another daemon
    config needs a `sim:` section (or a board config)."""
    with pytest.raises(SimConfigError, match=r"no `sim:` section.*hydrod run --config"):
        load_sim_config(REPO / "configs" / "sim-15kg.yaml")
    with pytest.raises(SimConfigError, match=r"no `sim:` section.*add a `sim:` section"):
        load_sim_config(REPO / "configs" / "rig.yaml")


def test_layered_board_configs_override_key_by_key(tmp_path: Path) -> None:
    over = tmp_path / "over.yaml"
    over.write_text("board_id: 7\ntransport: {bus_kwargs: {port: 23999}}\n")
    cfg = load_sim_config([REPO / "configs" / "boards" / "udp.yaml", over])
    assert cfg.board_id == 7
    assert isinstance(cfg.transport, CanTransport)
    assert cfg.transport.bus_kwargs == {"port": 23999}
    assert cfg.transport.channel == "ff11::1:3"  # the rest of the base is kept


@pytest.mark.parametrize("name", ["udp.yaml", "pty.yaml"])
def test_shipped_example_configs_are_valid(name: str) -> None:
    assert isinstance(load_sim_config(REPO / "configs" / "boards" / name), SimConfig)


@pytest.mark.parametrize(
    ("change", "field", "reason"),
    [
        ({"command_timeout_ms": 149}, "command_timeout_ms: 149 — ", "1.5 sample periods"),
        ({"timing": "fast"}, "timing: 'fast' — ", "'realtime' or 'lockstep'"),
        ({"plant": {"name": "bathtub"}}, "plant.name: 'bathtub' — ", "unknown plant"),
        ({"colour": "red"}, "colour: 'red' — ", "unknown key"),
        ({"plant": {"name": "table1", "wat": 1}}, "plant.wat: 1 — ", "unknown"),
        ({"plant": {"name": "hydraulic", "bore_mm": -1}}, "plant.bore_mm: -1 — ", "> 0"),
        ({"y0_mm": 500}, "y0_mm: 500 — ", "stroke"),
        (
            {"transport": {"kind": "can", "interface": "udp_multicast", "channel": "239.0.0.1"}},
            "transport.channel: '239.0.0.1' — ",
            "ff11",
        ),
        (
            {"transport": {"kind": "can", "interface": "x", "channel": "y", "node_id": 200}},
            "transport.node_id: 200 — ",
            "127",
        ),
        ({"transport": {"kind": "serial"}}, "transport.port: (absent) — ", "missing"),
        ({"transport": {"kind": "usb"}}, "transport.kind: 'usb' — ", "unknown kind"),
        ({"firmware_version": "1.2"}, "firmware_version: '1.2' — ", "MAJOR.MINOR.PATCH"),
        ({"calibration": {"adc_bits": 20}}, "calibration.adc_bits: 20 — ", "8..16"),
        ({"transducers": {"a": {"noise_bar": -1}}}, "transducers.a.noise_bar: -1 — ", ">= 0"),
        ({"over_pressure_bar": 300}, "over_pressure_bar: 300 — ", "full scale"),
        ({"faults": [{"fault": {"kind": "board_reset"}}]}, "faults[0]: {...} — ", "exactly one"),
        (
            {"faults": [{"at_s": 1, "fault": {"kind": "drop_replies", "count": 0}}]},
            "faults[0].fault.count: 0 — ",
            ">= 1",
        ),
    ],
)
def test_invalid_configs_name_field_value_and_reason(
    change: dict[str, Any], field: str, reason: str
) -> None:
    """`path: value — reason`, as hydrod's own config errors (no pydantic wording)."""
    with pytest.raises(SimConfigError) as info:
        parse_sim_config({**BASE, **change})
    [line] = info.value.errors
    assert line.startswith(field) and reason in line, line
    assert "Input should" not in line and "Field required" not in line, line


def test_unreadable_and_non_mapping_files_are_refused_clearly(tmp_path: Path) -> None:
    with pytest.raises(SimConfigError, match="cannot read"):
        load_sim_config(tmp_path / "missing.yaml")
    bad = tmp_path / "list.yaml"
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(SimConfigError, match="must be a mapping"):
        load_sim_config(bad)
    broken = tmp_path / "broken.yaml"
    broken.write_text("transport: [\n")
    with pytest.raises(SimConfigError, match="YAML syntax error"):
        load_sim_config(broken)

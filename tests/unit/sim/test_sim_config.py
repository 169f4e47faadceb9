"""SimConfig: defaults, the `sim:` section loader, and errors that name field, value and reason."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from firmware_protocol.scaling import Calibration
from sim_target.config import SimConfig, SimConfigError, load_sim_config, parse_sim_config

REPO = Path(__file__).resolve().parents[3]

BASE: dict[str, Any] = {
    "transport": {"kind": "can", "interface": "udp_multicast", "channel": "ff11::1:3"},
    "plant": {"name": "table1"},
}


def test_defaults_follow_the_protocol_and_the_paper() -> None:
    cfg = parse_sim_config(BASE)
    assert cfg.timing == "realtime"
    assert cfg.sample_period_s == 0.1
    assert cfg.command_timeout_ms == 300
    assert cfg.plant.mass == "15kg"
    assert cfg.calibration.to_calibration() == Calibration()
    assert cfg.transport.kind == "can" and cfg.transport.node_id == 1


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
    with pytest.raises(SimConfigError, match=r"sim\.board_id: value=-1: "):
        load_sim_config(path)


@pytest.mark.parametrize("name", ["sim-board-udp.yaml", "sim-board-pty.yaml"])
def test_shipped_example_configs_are_valid(name: str) -> None:
    assert isinstance(load_sim_config(REPO / "configs" / name), SimConfig)


@pytest.mark.parametrize(
    ("change", "field", "reason"),
    [
        ({"command_timeout_ms": 149}, "command_timeout_ms", "1.5 sample periods"),
        ({"timing": "fast"}, "timing", "realtime"),
        ({"plant": {"name": "bathtub"}}, "plant.name", "unknown plant 'bathtub'"),
        ({"colour": "red"}, "colour", "Extra inputs"),
        ({"plant": {"name": "table1", "wat": 1}}, "plant", "'wat'"),
        ({"plant": {"name": "hydraulic", "bore_mm": -1}}, "plant", "bore_mm"),
        ({"y0_mm": 500}, "y0_mm", "stroke"),
        ({"transport": {"kind": "can", "interface": "udp_multicast", "channel": "239.0.0.1"}},
         "transport.can", "ff11"),
        ({"transport": {"kind": "can", "interface": "x", "channel": "y", "node_id": 200}},
         "transport.can.node_id", "127"),
        ({"transport": {"kind": "serial"}}, "transport.serial.port", "Field required"),
        ({"transport": {"kind": "usb"}}, "transport", "kind"),
        ({"firmware_version": "1.2"}, "firmware_version", "MAJOR.MINOR.PATCH"),
        ({"calibration": {"adc_bits": 20}}, "calibration.adc_bits", "16"),
        ({"transducers": {"a": {"noise_bar": -1}}}, "transducers.a.noise_bar", "0"),
        ({"over_pressure_bar": 300}, "over_pressure_bar", "full scale"),
        ({"faults": [{"fault": {"kind": "board_reset"}}]}, "faults.0", "exactly one"),
        ({"faults": [{"at_s": 1, "fault": {"kind": "drop_replies", "count": 0}}]},
         "faults.0.fault.drop_replies.count", "greater than or equal to 1"),
    ],
)
def test_invalid_configs_name_field_value_and_reason(
    change: dict[str, Any], field: str, reason: str
) -> None:
    with pytest.raises(SimConfigError) as info:
        parse_sim_config({**BASE, **change})
    text = str(info.value)
    assert field in text and reason in text, text
    # Cross-field checks name their fields in the reason; a missing field has no value.
    if field not in ("faults.0", "transport", "transport.can", "transport.serial.port", "plant"):
        assert "value=" in text, text


def test_unreadable_and_non_mapping_files_are_refused_clearly(tmp_path: Path) -> None:
    with pytest.raises(SimConfigError, match="cannot read"):
        load_sim_config(tmp_path / "missing.yaml")
    bad = tmp_path / "list.yaml"
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(SimConfigError, match="must be a mapping"):
        load_sim_config(bad)
    broken = tmp_path / "broken.yaml"
    broken.write_text("transport: [\n")
    with pytest.raises(SimConfigError, match="not valid YAML"):
        load_sim_config(broken)

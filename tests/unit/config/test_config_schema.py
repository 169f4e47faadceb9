"""`hydrod config-schema` describes the config hydrod accepts: valid JSON Schema 2020-12, every
shipped config validates against it (a `link.kind: sim` one too, with YAML's bare `null`),
invalid configs are rejected by both the schema and hydrod, and every property is described
(an editor's YAML language server shows the descriptions)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import yaml

from hydrod.cli import main as cli_main
from hydrod.config import ConfigError, parse_config

REPO = Path(__file__).resolve().parents[3]
SHIPPED = sorted((REPO / "configs").rglob("*.yaml"))
DAEMON = [p for p in SHIPPED if p.parent.name != "boards"]
BOARDS = [p for p in SHIPPED if p.parent.name == "boards"]


@pytest.fixture(scope="module")
def schema() -> dict[str, Any]:
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert cli_main(["config-schema"]) == 0
    doc: dict[str, Any] = json.loads(out.getvalue())
    return doc


@pytest.fixture(scope="module")
def validator(schema: dict[str, Any]) -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(schema)


def test_the_schema_is_json_schema_2020_12(schema: dict[str, Any]) -> None:
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["additionalProperties"] is False and schema["required"] == ["link"]


def _properties(node: Any, path: str = "") -> list[tuple[str, dict[str, Any]]]:
    found = []
    if isinstance(node, dict):
        for name, prop in (node.get("properties") or {}).items():
            found.append((f"{path}.{name}", prop))
        for key, value in node.items():
            found += _properties(value, f"{path}/{key}")
    elif isinstance(node, list):
        for i, value in enumerate(node):
            found += _properties(value, f"{path}[{i}]")
    return found


def test_every_property_has_a_description(schema: dict[str, Any]) -> None:
    props = _properties(schema)
    assert len(props) > 150  # every section's, the board's and the faults' included
    missing = [path for path, prop in props if not prop.get("description")]
    assert missing == []


def test_the_sections_defined_in_the_control_core_and_the_protocol_are_described(
    schema: dict[str, Any],
) -> None:
    """The controller's and the calibration's descriptions are their dataclasses' attribute
    docstrings (one definition: hydrod/control/params.py, firmware_protocol/scaling.py)."""
    defs = schema["$defs"]
    assert "proportional gain" in defs["PidGains"]["properties"]["kp_v_per_mm"]["description"]
    assert (
        "encoder resolution"
        in defs["Calibration"]["properties"]["encoder_mm_per_count"]["description"]
    )
    assert defs["PidGains"]["additionalProperties"] is False


@pytest.mark.parametrize("path", DAEMON, ids=lambda p: p.name)
def test_every_shipped_config_validates_against_the_schema(
    path: Path, validator: jsonschema.Draft202012Validator
) -> None:
    errors = [e.message for e in validator.iter_errors(yaml.safe_load(path.read_text()))]
    assert errors == []


@pytest.mark.parametrize("path", BOARDS, ids=lambda p: p.name)
def test_board_configs_validate_against_the_boards_schema(path: Path) -> None:
    from sim_target.config import SimConfig

    board = jsonschema.Draft202012Validator(SimConfig.model_json_schema())
    assert [e.message for e in board.iter_errors(yaml.safe_load(path.read_text()))] == []


ACCEPTED = [
    ("a sim link with nothing but its kind", "link: {kind: sim}\n"),
    ("a sim link's board without transport or plant", "link: {kind: sim, board: {y0_mm: 100}}\n"),
    (
        "YAML's bare null for the missed-sample command",
        "link: {kind: can}\nsafety: {missed_sample_command: null}\n",
    ),
    (
        "a sim section with its transport",
        "link: {kind: can}\nsim: {transport: {kind: serial, port: /tmp/x}}\n",
    ),
    (
        "a hydraulic plant with mass_kg",
        "link: {kind: sim, board: {plant: {name: hydraulic, mass_kg: 7.5}, y0_mm: 100}}\n",
    ),
]


@pytest.mark.parametrize(("case", "text"), ACCEPTED, ids=[c[0] for c in ACCEPTED])
def test_what_hydrod_accepts_the_schema_accepts(
    case: str, text: str, validator: jsonschema.Draft202012Validator
) -> None:
    data = yaml.safe_load(text)
    parse_config(data)
    assert [e.message for e in validator.iter_errors(data)] == []


REJECTED = [
    ("unknown top-level key", {"link": {"kind": "can"}, "perod_s": 0.1}),
    (
        "unknown key in a control-core section",
        {"link": {"kind": "can"}, "controller": {"pid": {"kp": 1.0}}},
    ),
    ("unknown link kind", {"link": {"kind": "ethercat"}}),
    ("no link", {"period_s": 0.1}),
    ("node id beyond 127", {"link": {"kind": "can", "node_id": 300}}),
    ("negative period", {"link": {"kind": "can"}, "period_s": -1}),
    (
        "unknown missed-sample command",
        {"link": {"kind": "can"}, "safety": {"missed_sample_command": "zero"}},
    ),
    ("unknown reference kind", {"link": {"kind": "can"}, "reference": {"kind": "triangle"}}),
    ("flush interval beyond 1 s", {"link": {"kind": "can"}, "logging": {"flush_interval_s": 5}}),
    ("unknown controller mode", {"link": {"kind": "can"}, "controller": {"mode": "lqr"}}),
    (
        "a transport for the embedded board",
        {"link": {"kind": "sim", "board": {"transport": {"kind": "serial", "port": "x"}}}},
    ),
    (
        "a calibration that is no number",
        {"link": {"kind": "can"}, "calibration": {"adc_bits": "twelve"}},
    ),
]


@pytest.mark.parametrize(("case", "data"), REJECTED, ids=[c[0] for c in REJECTED])
def test_invalid_configs_are_rejected_by_the_schema_and_by_hydrod(
    case: str, data: dict[str, Any], validator: jsonschema.Draft202012Validator
) -> None:
    assert list(validator.iter_errors(data)), case
    with pytest.raises(ConfigError):
        parse_config(data)


def test_ten_invalid_configs_at_least() -> None:
    assert len(REJECTED) >= 10

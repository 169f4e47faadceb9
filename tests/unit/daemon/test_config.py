"""Config validation: every bad config is refused with a line naming field path, value, reason;
every shipped config passes `hydrod check-config`; each setting is defined once."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from firmware_protocol.scaling import Calibration
from hydrod.cli import main as cli_main
from hydrod.config import (
    ConfigError,
    HydrodConfig,
    SimLinkConfig,
    controller_params,
    effective_data,
    load_config,
    make_reference,
    parse_config,
    resolved_yaml,
)
from hydrod.control import ControlConfigError
from hydrod.control.params import (
    PAPER_INITIAL_RELATIVE_ERROR,
    TABLE1_COEFFICIENTS,
    ControllerParams,
    ControllerSettings,
    NominalModel,
)
from hydrod.daemon import build_control

REPO = Path(__file__).resolve().parents[3]
CONFIGS = REPO / "configs"
SIM = {"kind": "sim", "board": {"y0_mm": 100.0}}


def errors_of(data: Any) -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse_config(data)
    return info.value.errors


BAD_CONFIGS: list[tuple[str, dict[str, Any], str]] = [
    (
        "node id above the CAN range",
        {"link": {"kind": "can", "node_id": 300}},
        "link.node_id: 300 — must be <= 127",
    ),
    (
        "unknown key in a section",
        {"link": {"kind": "can", "nodeid": 3}},
        "link.nodeid: 3 — unknown key",
    ),
    ("unknown top-level key", {"link": SIM, "perod_s": 0.1}, "perod_s: 0.1 — unknown key"),
    ("unknown link kind", {"link": {"kind": "ethercat"}}, "link.kind: 'ethercat' — unknown kind"),
    ("link without kind", {"link": {"port": "/dev/ttyS0"}}, "link.kind: (absent) — missing"),
    (
        "serial link without a port",
        {"link": {"kind": "serial"}},
        "link.port: (absent) — required field is missing",
    ),
    ("no link at all", {}, "link: (absent) — required field is missing"),
    ("negative period", {"link": SIM, "period_s": -1}, "period_s: -1 — must be > 0"),
    (
        "rest hold leaves before it enters",
        {"link": SIM, "controller": {"rest_guard": {"hold_counts": [60, 30]}}},
        "controller.rest_guard.hold_counts: [60, 30] — must be [enter, leave] with 0 <= enter <= "
        "leave",
    ),
    ("period not a number", {"link": SIM, "period_s": "fast"}, "period_s: 'fast' —"),
    (
        "non-finite limit",
        {"link": SIM, "safety": {"max_pressure_bar": float("inf")}},
        "safety.max_pressure_bar: inf — must be a finite number",
    ),
    (
        "soft limits reversed",
        {"link": SIM, "safety": {"position_min_mm": 50, "position_max_mm": 10}},
        "safety.position_min_mm: 50 — must be < position_max_mm (10.0)",
    ),
    (
        "unknown controller mode",
        {"link": SIM, "controller": {"mode": "lqr"}},
        "controller.mode: 'lqr' — must be one of 'pid', 'none', 'static', 'coulomb' or 'both'",
    ),
    (
        "c outside the paper's range",
        {"link": SIM, "controller": {"adaptation": {"c": 2}}},
        "controller.adaptation.c: 2 — must lie in [0.95, 0.99] (paper eq. 18)",
    ),
    (
        "a negative gain of the control core",
        {"link": SIM, "controller": {"pid": {"kp_v_per_mm": -1}}},
        "controller.pid.kp_v_per_mm: -1 — must be >= 0",
    ),
    (
        "nominal model without the integrator",
        {"link": SIM, "controller": {"nominal": {"a1": 1.5, "a2": -0.9}}},
        "controller.nominal: a1+a2=0.6 — must be 1 (pole at z=1, the cylinder integrates)",
    ),
    (
        "non-minimum-phase nominal model",
        {"link": SIM, "controller": {"nominal": {"b0": 0.01, "b1": 0.02}}},
        "controller.nominal.b1: 0.02 — plant zero",
    ),
    (
        "initial error out of range",
        {"link": SIM, "controller": {"initial_relative_error": 1}},
        "controller.initial_relative_error: 1 — must lie in [-0.9, 0.9]",
    ),
    (
        "velocity zero below two counts",
        {"link": SIM, "controller": {"adaptation": {"velocity_zero_counts": 1}}},
        "controller.adaptation.velocity_zero_counts: 1 — must be >= 2",
    ),
    (
        "unknown key in a control-core section",
        {"link": SIM, "controller": {"pid": {"kp": 1}}},
        "controller.pid.kp: 1 — unknown key (not a field of this section); did you mean "
        "'kp_v_per_mm'?",
    ),
    (
        "calibration refused by its one definition",
        {"link": SIM, "calibration": {"adc_bits": 20}},
        "calibration.adc_bits: 20 — must be 8..16 (u16 on the wire)",
    ),
    (
        "unknown reference kind",
        {"link": SIM, "reference": {"kind": "triangle"}},
        "reference.kind: 'triangle' — unknown kind",
    ),
    (
        "square wave whose half period is no whole number of samples",
        {"link": SIM, "reference": {"kind": "square", "period_s": 0.15}},
        "reference.period_s: 0.15 — half a period must be a whole number",
    ),
    (
        "FIFO priority out of range",
        {"link": SIM, "scheduling": {"fifo_priority": 120}},
        "scheduling.fifo_priority: 120 — must be <= 99",
    ),
    (
        "flush interval too long for crash safety",
        {"link": SIM, "logging": {"flush_interval_s": 5}},
        "logging.flush_interval_s: 5 — must be <= 1",
    ),
    (
        "flush interval so short the writer would spin",
        {"link": SIM, "logging": {"flush_interval_s": 1e-6}},
        "logging.flush_interval_s: 1e-06 — must be >= 0.001",
    ),
    (
        "unknown plant in the embedded board",
        {"link": {"kind": "sim", "board": {"plant": {"name": "steam"}}}},
        "link.board.plant.name: 'steam' — unknown plant",
    ),
    (
        "transport given for an embedded board (hydrod picks it)",
        {"link": {"kind": "sim", "board": {"transport": {"kind": "serial", "port": "x"}}}},
        "link.board.transport: {...} — leave `transport` out",
    ),
    (
        "time_scale on a real-time link",
        {"link": {"kind": "can"}, "time_scale": 5},
        "time_scale: 5 — != 1 needs link.kind 'sim'",
    ),
    (
        "sample timeout longer than the period",
        {"link": {"kind": "can", "sample_timeout_s": 0.2}},
        "link.sample_timeout_s: 0.2 — must be < the loop period (0.1 s)",
    ),
    (
        "valve limit beyond the DAC",
        {"link": SIM, "safety": {"max_valve_volts": 12}},
        "safety.max_valve_volts: 12 — exceeds the DAC full scale",
    ),
    (
        "stroke other than the board plant's",
        {"link": SIM, "safety": {"stroke_mm": 150}},
        "safety.stroke_mm: 150 — must equal the virtual board plant's stroke (200 mm)",
    ),
    (
        "bad list element",
        {"link": SIM, "scheduling": {"cpu_affinity": [0, -1]}},
        "scheduling.cpu_affinity[1]: -1 — must be >= 0",
    ),
    (
        "unknown missed-sample command",
        {"link": SIM, "safety": {"missed_sample_command": "zero"}},
        "safety.missed_sample_command: 'zero' —",
    ),
    (
        "a section that is no mapping",
        {"link": SIM, "controller": [1, 2]},
        "controller: [1, 2] — must be a mapping (a section of keys)",
    ),
]


@pytest.mark.parametrize(("case", "data", "expected"), BAD_CONFIGS, ids=[c[0] for c in BAD_CONFIGS])
def test_bad_config_is_refused_naming_the_field(
    case: str, data: dict[str, Any], expected: str
) -> None:
    """Each broken config gives an error line that contains the path, value and reason."""
    lines = errors_of(data)
    assert any(expected in line for line in lines), f"{case}: {lines}"


def test_all_errors_are_reported_at_once() -> None:
    """Two problems in one file give two lines, not just the first."""
    lines = errors_of({"link": {"kind": "can", "node_id": 0}, "period_s": 0})
    assert len(lines) == 2
    assert lines[0].startswith("link.node_id: 0")
    assert lines[1].startswith("period_s: 0")


def test_a_bad_period_is_reported_once_not_again_for_the_embedded_board() -> None:
    """The board takes period_s as its sample period; a bad period_s is one error, at
    period_s (not a second one at link.board.sample_period_s)."""
    lines = errors_of({"link": SIM, "period_s": -1})
    assert lines == ["period_s: -1 — must be > 0"]


def test_errors_carry_the_line_of_the_file(tmp_path: Path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text("link:\n  kind: can\n  node_id: 300\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.errors == ["link.node_id: 300 — must be <= 127 (line 3)"]


SHIPPED = sorted(CONFIGS.rglob("*.yaml"))
DAEMON_CONFIGS = [p for p in SHIPPED if "link" in yaml.safe_load(p.read_text())]
BOARD_CONFIGS = [p for p in SHIPPED if p not in DAEMON_CONFIGS]


def test_the_shipped_configs_are_found_and_board_configs_live_apart() -> None:
    """Daemon configs in configs/, the virtual board's own in configs/boards/ (the specs below
    cover both kinds; they cannot pass empty)."""
    assert len(DAEMON_CONFIGS) >= 7 and len(BOARD_CONFIGS) >= 2
    assert all(p.parent == CONFIGS / "boards" for p in BOARD_CONFIGS)
    assert all(p.parent == CONFIGS for p in DAEMON_CONFIGS)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: str(p.relative_to(CONFIGS)))
def test_every_shipped_config_passes_check_config(
    path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`hydrod check-config FILE` exits 0 for every file in configs/ (a board config is
    recognised and validated as one) and prints the resolved config, which validates again."""
    assert cli_main(["check-config", str(path)]) == 0, capsys.readouterr().err
    captured = capsys.readouterr()
    printed = yaml.safe_load(captured.out)
    if path in BOARD_CONFIGS:
        from sim_target.config import parse_sim_config

        assert "a virtual-board config" in captured.err
        assert parse_sim_config(printed) == parse_sim_config(yaml.safe_load(path.read_text()))
    else:
        assert parse_config(printed) is not None


@pytest.mark.parametrize("path", DAEMON_CONFIGS, ids=lambda p: p.name)
def test_shipped_daemon_configs_build_a_controller(path: Path) -> None:
    cfg = load_config(path)
    build_control(cfg)


def test_embedded_board_samples_at_the_daemon_period() -> None:
    """A sim board without its own sample_period_s takes period_s from the daemon."""
    cfg = parse_config({"link": SIM, "period_s": 0.05})
    assert cfg.link.board.sample_period_s == 0.05  # type: ignore[union-attr]


def test_an_unquoted_yaml_null_missed_sample_command_means_the_valve_null(tmp_path: Path) -> None:
    """YAML reads `missed_sample_command: null` as None: that is the (default) valve null."""
    for text, expected in (("null", "null"), ("'null'", "null"), ("hold", "hold")):
        path = tmp_path / "c.yaml"
        path.write_text(f"link: {{kind: sim}}\nsafety: {{missed_sample_command: {text}}}\n")
        assert load_config(path).safety.missed_sample_command == expected, text


def test_yaml_syntax_error_names_the_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("link:\n  kind: can\n   node_id: 3\n")
    with pytest.raises(ConfigError) as info:
        load_config(bad)
    assert "YAML syntax error" in info.value.errors[0] and "line 3" in info.value.errors[0]


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(tmp_path / "nope.yaml")
    assert "cannot read the file" in info.value.errors[0]


def test_check_config_prints_the_effective_config_and_exits_0(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Every default filled in, and the ones that follow from other settings computed: the
    sample timeout (min(period/2, 50 ms)), the stroke (the board plant's), the MRAC's dead zone
    ε0 and break-away hysteresis (= ε0), not `null`."""
    assert cli_main(["check-config", str(CONFIGS / "sim-table1-15kg.yaml")]) == 0
    out = yaml.safe_load(capsys.readouterr().out)
    assert out["safety"]["missed_sample_budget"] == 3  # a default, filled in
    assert out["reference"]["amplitude_mm"] == 20.0
    assert out["link"]["sample_timeout_s"] == 0.05
    assert out["safety"]["stroke_mm"] == 200.0
    eps0 = out["controller"]["adaptation"]["epsilon0_volts"]
    # ½·q·(1 + |a1| + |a2|)/b̂0(0) with b̂0(0) = 1.4·b0 (the file's 40 % start)
    assert eps0 == pytest.approx(0.5 * 0.001 * (1 + 1.9685 + 0.9685) / (0.2174 * 1.4))
    assert out["controller"]["rest_guard"]["break_away_hysteresis_volts"] == eps0


@pytest.mark.parametrize("path", DAEMON_CONFIGS, ids=lambda p: p.name)
def test_the_effective_config_runs_the_same(path: Path) -> None:
    """check-config's output is a config with the same effective form, whose controller gives
    bit-identical commands on the same samples (its computed defaults are the ones used)."""
    cfg = load_config(path)
    again = parse_config(effective_data(cfg))
    assert effective_data(again) == effective_data(cfg)
    assert again.sample_timeout_s == cfg.sample_timeout_s
    a, b = build_control(cfg).controller, build_control(again).controller
    for k in range(300):
        r = 100.0 + (20.0 if k % 100 < 50 else 0.0)
        y = 100.0 + 0.001 * round(370 * (k % 40))  # whole encoder counts
        assert a.step(r, y) == b.step(r, y)
        ta, tb = a.telemetry_values(), b.telemetry_values()
        assert list(ta) == list(tb)
        assert np.array_equal(
            np.array(list(ta.values()), dtype=float),
            np.array(list(tb.values()), dtype=float),
            equal_nan=True,
        )


def test_check_config_exits_2_with_the_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """2, as for every command that reads an invalid config; the errors on stderr."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("link: {kind: can, node_id: 300}\nsafety: {fault_policy: shrug}\n")
    assert cli_main(["check-config", str(bad)]) == 2
    captured = capsys.readouterr()
    assert "link.node_id: 300 — must be <= 127" in captured.err
    assert "safety.fault_policy: 'shrug'" in captured.err
    assert captured.out == ""


def test_check_config_json_on_an_invalid_file_is_a_json_error_document(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`--json`: one JSON document on stdout, each error with path, value, message, file, line
    (a missing key has no value)."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("link: {kind: serial}\nperiod_s: -1\ncontroller:\n  pid: {kp_v_per_mm: -2}\n")
    assert cli_main(["check-config", "--json", str(bad)]) == 2
    doc = json.loads(capsys.readouterr().out)
    assert doc["valid"] is False and doc["source"] == str(bad)
    by_path = {e["path"]: e for e in doc["errors"]}
    assert by_path["period_s"] == {
        "path": "period_s",
        "value": -1,
        "message": "must be > 0",
        "file": str(bad),
        "line": 2,
    }
    assert by_path["controller.pid.kp_v_per_mm"]["value"] == -2
    assert by_path["controller.pid.kp_v_per_mm"]["line"] == 4
    assert "value" not in by_path["link.port"]
    assert by_path["link.port"]["message"] == "required field is missing"


def test_check_config_json_on_a_file_that_is_no_yaml(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("link: {kind: can\n")
    assert cli_main(["check-config", "--json", str(bad)]) == 2
    doc = json.loads(capsys.readouterr().out)
    [error] = doc["errors"]
    assert error["path"] is None and "YAML syntax error" in error["message"]
    assert error["line"] == 2


def test_check_config_json_on_a_valid_file_prints_the_config(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert cli_main(["check-config", "--json", str(CONFIGS / "sim-serial.yaml")]) == 0
    assert parse_config(json.loads(capsys.readouterr().out)).link.kind == "sim"


def test_run_with_bad_config_exits_2_naming_the_field(tmp_path: Path) -> None:
    """`hydrod run` on a broken config: exit status 2 and the field on stderr."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("link: {kind: serial, port: /dev/null, baudrate: -5}\n")
    proc = subprocess.run(
        [sys.executable, "-m", "hydrod", "run", "--config", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "link.baudrate: -5 — must be > 0" in proc.stderr


def test_file_reference_reads_one_value_per_sample(tmp_path: Path) -> None:
    """`reference: {kind: file}`: one r per line (or `t,r` rows), comments and blanks skipped;
    the last value is held."""
    path = tmp_path / "r.csv"
    path.write_text("# t_s, r_mm\n0.0, 1.5\n0.1, 2.5\n\n0.2, 3.0  # last\n")
    cfg = parse_config({"link": SIM, "reference": {"kind": "file", "path": str(path)}})
    ref = make_reference(cfg)
    assert [ref(k) for k in range(5)] == [1.5, 2.5, 3.0, 3.0, 3.0]


def test_file_reference_with_a_bad_line_names_file_and_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "r.txt"
    path.write_text("1.0\nabc\n")
    cfg = parse_config({"link": SIM, "reference": {"kind": "file", "path": str(path)}})
    with pytest.raises(ControlConfigError, match=r"r\.txt:2"):
        make_reference(cfg)
    conf = tmp_path / "c.yaml"
    conf.write_text(yaml.safe_dump({"link": SIM, "reference": {"kind": "file", "path": str(path)}}))
    assert cli_main(["check-config", str(conf)]) == 2
    assert "reference.path: " in capsys.readouterr().err


@pytest.mark.parametrize("path", DAEMON_CONFIGS, ids=lambda p: p.name)
def test_resolved_config_reads_back_to_the_same_config(path: Path) -> None:
    """The MCAP metadata's resolved config (YAML and JSON) is itself the same config."""
    cfg = load_config(path)
    assert parse_config(yaml.safe_load(resolved_yaml(cfg))) == cfg
    assert parse_config(cfg.model_dump(mode="json")) == cfg


def _runs_the_hydraulic_plant(path: Path) -> bool:
    link = load_config(path).link
    return isinstance(link, SimLinkConfig) and link.board.plant.name == "hydraulic"


HYDRAULIC_CONFIGS = [p for p in DAEMON_CONFIGS if _runs_the_hydraulic_plant(p)]


def test_the_hydraulic_sim_configs_are_all_checked() -> None:
    """The spec below covers the two shipped hydraulic-plant configs (it cannot pass empty)."""
    assert {p.name for p in HYDRAULIC_CONFIGS} >= {"sim-15kg.yaml", "sim-1.5kg.yaml"}


@pytest.mark.parametrize("path", HYDRAULIC_CONFIGS, ids=lambda p: p.name)
def test_hydraulic_configs_give_the_controller_the_plants_own_linearisation(path: Path) -> None:
    """A config that runs the `hydraulic` plant gives the MRAC that plant's nominal model and
    valve-referred friction, as sim_target.plants.linearise computes them from the board's own
    plant parameters at the daemon's period (extending direction, w_op = 3 V, as PLANTS.md
    recommends), to the digits the file gives (6 significant, friction 5): not Table 1's
    model, and it cannot drift when the plant changes."""
    from sim_target.plants.hydraulic import HydraulicParams
    from sim_target.plants.linearise import friction_in_volts, linearise

    cfg = load_config(path)
    assert isinstance(cfg.link, SimLinkConfig)
    params = HydraulicParams.from_mapping(cfg.link.board.plant.mapping())
    lm = linearise(params, 3.0, cfg.period_s)
    fv = friction_in_volts(params, 3.0, cfg.period_s)
    nom, fr = cfg.controller.nominal, cfg.controller.friction
    assert nom.a1 == pytest.approx(lm.a1, abs=1e-9)
    assert nom.a2 == pytest.approx(lm.a2, abs=1e-9)
    assert nom.b0 == pytest.approx(lm.b0, rel=1e-5)
    assert nom.b1 == pytest.approx(lm.b1, rel=1e-5)
    for name in ("f_s_pos_volts", "f_s_neg_volts", "f_c_pos_volts", "f_c_neg_volts"):
        assert getattr(fr, name) == pytest.approx(getattr(fv, name), rel=1e-4), name


def test_the_rest_guard_reaches_the_controller() -> None:
    """controller.rest_guard maps onto the MRAC's rest hold (hydrod/control/mrac.py)."""
    on = controller_params(
        parse_config(
            {
                "link": SIM,
                "controller": {
                    "rest_guard": {"hold_counts": [30, 60], "break_away_hysteresis_volts": 0.02}
                },
            }
        )
    )
    assert (
        on.rest_guard.enabled,
        on.rest_guard.hold_counts,
        on.rest_guard.break_away_hysteresis_volts,
    ) == (True, (30.0, 60.0), 0.02)
    off = controller_params(
        parse_config(
            {"link": SIM, "controller": {"rest_guard": {"enabled": False, "hold_counts": None}}}
        )
    )
    assert (off.rest_guard.enabled, off.rest_guard.hold_counts) == (False, None)


# ---- one source of truth ---------------------------------------------------------------------


def test_the_controller_section_is_the_control_cores_own_settings() -> None:
    """`controller:` is hydrod.control's ControllerSettings, defaults and all: an empty section
    is ControllerSettings(), and the params a run builds are those settings bound to the loop
    (period, encoder quantum, the smaller of the two valve limits)."""
    cfg = parse_config(
        {
            "link": SIM,
            "period_s": 0.05,
            "safety": {"max_valve_volts": 8.0},
            "calibration": {"encoder_mm_per_count": 0.002},
        }
    )
    assert cfg.controller == ControllerSettings()
    params = controller_params(cfg)
    assert params == ControllerParams(
        sample_period_s=0.05, encoder_quantum_mm=0.002, w_max_volts=8.0
    )
    assert params.v_zero_mm_s == pytest.approx(10 * 0.002 / 0.05)
    assert params.reference == ControllerSettings().reference_model.discretised(0.05)


def test_a_rig_starts_at_its_nominal_values_the_paper_reproductions_40_percent_off() -> None:
    """initial_relative_error defaults to 0 (a rig's nominal values are its best guess); the
    sim configs that reproduce the paper's experiment set the paper's 0.4 themselves."""
    assert parse_config({"link": {"kind": "can"}}).controller.initial_relative_error == 0.0
    assert ControllerParams().initial_relative_error == 0.0
    for name in (
        "sim-table1-15kg.yaml",
        "sim-table1-1.5kg.yaml",
        "sim-udp-table1-15kg.yaml",
        "sim-serial.yaml",
        "sim-15kg.yaml",
        "sim-1.5kg.yaml",
    ):
        cfg = load_config(CONFIGS / name)
        assert cfg.controller.initial_relative_error == PAPER_INITIAL_RELATIVE_ERROR, name
    assert load_config(CONFIGS / "rig.yaml").controller.initial_relative_error == 0.0


def test_the_calibration_is_one_class_on_both_ends() -> None:
    """hydrod's `calibration:` and the virtual board's are firmware_protocol's Calibration
    itself, with its defaults."""
    from sim_target.config import BoardSettings

    cfg = parse_config({"link": SIM})
    assert type(cfg.calibration) is Calibration and cfg.calibration == Calibration()
    assert isinstance(cfg.link, SimLinkConfig)
    assert type(cfg.link.board.calibration) is Calibration
    assert BoardSettings.model_fields["calibration"].annotation is Calibration
    assert HydrodConfig.model_fields["calibration"].annotation is Calibration


def test_table1_is_defined_once() -> None:
    """The paper's Table 1 coefficients appear in one source file; the controller's default
    nominal model and the table1 plant take them from there."""
    from sim_target.plants.table1 import Table1Params

    sources = [
        p
        for d in ("hydrod", "sim_target", "firmware_protocol")
        for p in (REPO / d).rglob("*.py")
        if "1.9685" in p.read_text() or "1.7261" in p.read_text()
    ]
    assert sources == [REPO / "hydrod" / "control" / "params.py"]
    for mass, (mass_kg, a1, a2, b0, b1) in TABLE1_COEFFICIENTS.items():
        plant = Table1Params.preset(mass)
        assert (plant.mass_kg, plant.a1, plant.a2, plant.b0, plant.b1) == (mass_kg, a1, a2, b0, b1)
        assert NominalModel.table1(mass) == NominalModel(a1, a2, b0, b1)
    assert NominalModel() == NominalModel.table1("15kg")

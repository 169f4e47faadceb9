"""Config validation: every bad config is refused with a line naming field path, value, reason."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from hydrod.cli import main as cli_main
from hydrod.config import ConfigError, HydrodConfig, SimLinkConfig, load_config, parse_config
from hydrod.daemon import build_control, controller_params

CONFIGS = Path(__file__).resolve().parents[3] / "configs"
SIM = {"kind": "sim"}


def errors_of(data: Any) -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse_config(data)
    return info.value.errors


BAD_CONFIGS: list[tuple[str, dict[str, Any], str]] = [
    ("node id above the CAN range", {"link": {"kind": "can", "node_id": 300}},
     "link.node_id: 300 — must be <= 127"),
    ("unknown key in a section", {"link": {"kind": "can", "nodeid": 3}},
     "link.nodeid: 3 — unknown key"),
    ("unknown top-level key", {"link": SIM, "perod_s": 0.1}, "perod_s: 0.1 — unknown key"),
    ("unknown link kind", {"link": {"kind": "ethercat"}}, "link.kind: 'ethercat' — unknown kind"),
    ("link without kind", {"link": {"port": "/dev/ttyS0"}}, "link.kind: (absent) — missing"),
    ("serial link without a port", {"link": {"kind": "serial"}},
     "link.port: (absent) — required field is missing"),
    ("no link at all", {}, "link: (absent) — required field is missing"),
    ("negative period", {"link": SIM, "period_s": -1}, "period_s: -1 — must be > 0"),
    ("rest hold leaves before it enters",
     {"link": SIM, "controller": {"rest_guard": {"hold_counts": [60, 30]}}},
     "controller.rest_guard.hold_counts: [60, 30] — must be [enter, leave] with enter <= leave"),
    ("period not a number", {"link": SIM, "period_s": "fast"}, "period_s: 'fast' —"),
    ("non-finite limit", {"link": SIM, "safety": {"max_pressure_bar": float("inf")}},
     "safety.max_pressure_bar: inf — must be a finite number"),
    ("soft limits reversed", {"link": SIM, "safety": {"position_min_mm": 50,
                                                      "position_max_mm": 10}},
     "position_min_mm (50.0) must be < position_max_mm (10.0)"),
    ("unknown controller mode", {"link": SIM, "controller": {"mode": "lqr"}},
     "controller.mode: 'lqr' —"),
    ("c outside the paper's range", {"link": SIM, "controller": {"adaptation": {"c": 2}}},
     "controller.adaptation.c: 2 — must be <= 0.99"),
    ("nominal model without the integrator",
     {"link": SIM, "controller": {"nominal": {"a1": 1.5, "a2": -0.9}}},
     "controller.nominal: {...} — a1 + a2 = 0.6: must be 1"),
    ("unknown reference kind", {"link": SIM, "reference": {"kind": "triangle"}},
     "reference.kind: 'triangle' — unknown kind"),
    ("FIFO priority out of range", {"link": SIM, "scheduling": {"fifo_priority": 120}},
     "scheduling.fifo_priority: 120 — must be <= 99"),
    ("flush interval too long for crash safety", {"link": SIM,
                                                  "logging": {"flush_interval_s": 5}},
     "logging.flush_interval_s: 5 — must be <= 1"),
    ("flush interval so short the writer would spin", {"link": SIM,
                                                       "logging": {"flush_interval_s": 1e-6}},
     "logging.flush_interval_s: 1e-06 — must be >= 0.001"),
    ("unknown plant in the embedded board",
     {"link": {"kind": "sim", "board": {"plant": {"name": "steam"}}}},
     "link.board.plant.name: 'steam' — unknown plant"),
    ("transport given for an embedded board (hydrod picks it)",
     {"link": {"kind": "sim", "board": {"transport": {"kind": "serial", "port": "x"}}}},
     "link.board: {...} — leave `transport` out"),
    ("time_scale on a real-time link", {"link": {"kind": "can"}, "time_scale": 5},
     "time_scale (5.0) != 1 needs link.kind 'sim'"),
    ("sample timeout longer than the period", {"link": {"kind": "can",
                                                        "sample_timeout_s": 0.2}},
     "link.sample_timeout_s (0.2) must be < the loop period"),
    ("valve limit beyond the DAC", {"link": SIM, "safety": {"max_valve_volts": 12}},
     "exceeds the DAC full scale"),
    ("bad list element", {"link": SIM, "scheduling": {"cpu_affinity": [0, -1]}},
     "scheduling.cpu_affinity[1]: -1 — must be >= 0"),
    ("unknown missed-sample command", {"link": SIM, "safety": {"missed_sample_command": "zero"}},
     "safety.missed_sample_command: 'zero' —"),
]


@pytest.mark.parametrize(("case", "data", "expected"), BAD_CONFIGS,
                         ids=[c[0] for c in BAD_CONFIGS])
def test_bad_config_is_refused_naming_the_field(case: str, data: dict[str, Any],
                                                expected: str) -> None:
    """Each broken config gives an error line that contains the path, value and reason."""
    lines = errors_of(data)
    assert any(expected in line for line in lines), f"{case}: {lines}"


def test_all_errors_are_reported_at_once() -> None:
    """Two problems in one file give two lines, not just the first."""
    lines = errors_of({"link": {"kind": "can", "node_id": 0}, "period_s": 0})
    assert len(lines) == 2
    assert lines[0].startswith("link.node_id: 0")
    assert lines[1].startswith("period_s: 0")


# configs/sim-board-*.yaml are standalone virtual-board configs (sim_target's), not hydrod's.
DAEMON_CONFIGS = sorted(p for p in CONFIGS.glob("*.yaml") if not p.name.startswith("sim-board-"))


@pytest.mark.parametrize("path", DAEMON_CONFIGS, ids=lambda p: p.name)
def test_shipped_configs_are_valid_and_build_a_controller(path: Path) -> None:
    """Every file in configs/ validates and maps onto the control core's parameters."""
    cfg = load_config(path)
    build_control(cfg)


def test_embedded_board_samples_at_the_daemon_period() -> None:
    """A sim board without its own sample_period_s takes period_s from the daemon."""
    cfg = parse_config({"link": SIM, "period_s": 0.05})
    assert cfg.link.board.sample_period_s == 0.05  # type: ignore[union-attr]


def test_an_unquoted_yaml_null_missed_sample_command_means_the_valve_null(
        tmp_path: Path) -> None:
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
    assert "line 3" in info.value.errors[0]


def test_missing_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(tmp_path / "nope.yaml")
    assert "cannot read the file" in info.value.errors[0]


def test_check_config_prints_resolved_config_and_exits_0(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["check-config", str(CONFIGS / "sim-table1-15kg.yaml")]) == 0
    out = capsys.readouterr().out
    assert "missed_sample_budget: 3" in out  # a default, filled in
    assert "amplitude_mm: 20.0" in out


def test_check_config_exits_1_with_the_errors(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("link: {kind: can, node_id: 300}\nsafety: {fault_policy: shrug}\n")
    assert cli_main(["check-config", str(bad)]) == 1
    err = capsys.readouterr().err
    assert "link.node_id: 300 — must be <= 127" in err
    assert "safety.fault_policy: 'shrug'" in err


def test_config_schema_is_json_and_forbids_unknown_keys(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["config-schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["additionalProperties"] is False
    assert "link" in schema["required"]
    assert schema == json.loads(json.dumps(HydrodConfig.model_json_schema()))


def test_run_with_bad_config_exits_2_naming_the_field(tmp_path: Path) -> None:
    """`hydrod run` on a broken config: exit status 2 and the field on stderr."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("link: {kind: serial, port: /dev/null, baudrate: -5}\n")
    proc = subprocess.run([sys.executable, "-m", "hydrod", "run", "--config", str(bad)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "link.baudrate: -5 — must be > 0" in proc.stderr


def test_file_reference_reads_one_value_per_sample(tmp_path: Path) -> None:
    """`reference: {kind: file}`: one r per line (or `t,r` rows), comments and blanks skipped;
    the last value is held."""
    from hydrod.daemon import make_reference

    path = tmp_path / "r.csv"
    path.write_text("# t_s, r_mm\n0.0, 1.5\n0.1, 2.5\n\n0.2, 3.0  # last\n")
    cfg = parse_config({"link": SIM, "reference": {"kind": "file", "path": str(path)}})
    ref = make_reference(cfg)
    assert [ref(k) for k in range(5)] == [1.5, 2.5, 3.0, 3.0, 3.0]


def test_file_reference_with_a_bad_line_names_file_and_line(tmp_path: Path) -> None:
    from hydrod.control import ControlConfigError
    from hydrod.daemon import make_reference

    path = tmp_path / "r.txt"
    path.write_text("1.0\nabc\n")
    cfg = parse_config({"link": SIM, "reference": {"kind": "file", "path": str(path)}})
    with pytest.raises(ControlConfigError, match=r"r\.txt:2"):
        make_reference(cfg)


@pytest.mark.parametrize("path", DAEMON_CONFIGS, ids=lambda p: p.name)
def test_resolved_config_reads_back_to_the_same_config(path: Path) -> None:
    """check-config's output (and the MCAP metadata's JSON) is itself a valid config."""
    import yaml

    from hydrod.config import resolved_yaml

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
    on = controller_params(parse_config({"link": SIM, "controller": {
        "rest_guard": {"hold_counts": [30, 60], "break_away_hysteresis_volts": 0.02}}}))
    assert (on.rest_guard, on.rest_hold_counts, on.break_away_hysteresis_volts) == (
        True, (30.0, 60.0), 0.02)
    off = controller_params(parse_config({"link": SIM, "controller": {
        "rest_guard": {"enabled": False, "hold_counts": None}}}))
    assert (off.rest_guard, off.rest_hold_counts) == (False, None)

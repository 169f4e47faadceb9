"""The fragment `hydrod identify` writes is accepted by `hydrod run`'s config model."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml
from ident_builders import LIMITS, areas_from_plant, table1_target

from hydrod.cli import main
from hydrod.config import ConfigError, load_config
from hydrod.control.params import FrictionVolts, NominalModel
from hydrod.daemon import build_control
from hydrod.identify import identify
from hydrod.identify.fragment import (
    fragment_text,
    merged_config,
    validate_fragment,
)

ROOT = Path(__file__).resolve().parents[3]
BASE = ROOT / "configs" / "sim-table1-15kg.yaml"


@pytest.fixture(scope="module")
def fragment_yaml() -> str:
    target = table1_target("15kg", noise_bar=0.2)
    result = identify(target, LIMITS, areas_from_plant(target.plant))
    return fragment_text(result, "spec")


def test_fragment_has_the_nominal_model_and_friction_where_the_daemon_reads_them(
    fragment_yaml: str,
) -> None:
    """controller.nominal has exactly a1, a2, b0, b1; controller.friction the four volts."""
    data = yaml.safe_load(fragment_yaml)
    assert set(data) == {"controller"}
    assert set(data["controller"]["nominal"]) == {"a1", "a2", "b0", "b1"}
    assert set(data["controller"]["friction"]) == {
        "f_s_pos_volts",
        "f_s_neg_volts",
        "f_c_pos_volts",
        "f_c_neg_volts",
    }
    validate_fragment(data)


def test_fragment_merged_into_a_shipped_config_validates(fragment_yaml: str) -> None:
    """Merged into configs/sim-table1-15kg.yaml, the daemon's model takes the new values."""
    base = yaml.safe_load(BASE.read_text(encoding="utf-8"))
    data = yaml.safe_load(fragment_yaml)
    cfg = merged_config(base, data)
    build_control(cfg)  # what `hydrod run` builds its controller from
    assert cfg.controller.nominal.b0 == data["controller"]["nominal"]["b0"]
    assert cfg.controller.friction.f_s_pos_volts == data["controller"]["friction"]["f_s_pos_volts"]
    assert cfg.controller.mode == "both"  # the rest of the base config is kept


def test_forces_and_end_values_are_comments(fragment_yaml: str) -> None:
    """N values (not config keys) are documented as comments next to the values."""
    comments = [line for line in fragment_yaml.splitlines() if line.startswith("#")]
    text = "\n".join(comments)
    assert " N" in text and "F_c" in text and "Break-away" in text
    assert "residual RMS" in text


def test_an_unknown_fragment_key_is_refused() -> None:
    with pytest.raises(ConfigError, match="unexpected top-level key"):
        validate_fragment({"controller": {}, "identify": {}})


def test_cli_in_process_writes_a_fragment_hydrod_run_accepts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`hydrod identify --config F --in-process --out X` -> exit 0 and a valid fragment."""
    out = tmp_path / "frag.yaml"
    code = main(
        [
            "identify",
            "--config",
            str(BASE),
            "--in-process",
            "--out",
            str(out),
            "--velocity-repeats",
            "2",
        ]
    )
    assert code == 0
    frag = yaml.safe_load(out.read_text(encoding="utf-8"))
    # Layered on the config it came from (`hydrod run --config BASE --config X`), the
    # fragment's own values are the controller's: not the base's, which differ from them.
    cfg = load_config([BASE, out])
    base = load_config(BASE)
    assert cfg.controller.nominal == NominalModel(**frag["controller"]["nominal"])
    assert cfg.controller.friction == FrictionVolts(**frag["controller"]["friction"])
    assert cfg.controller.nominal != base.controller.nominal
    assert cfg.controller.friction != base.controller.friction
    assert cfg.controller.nominal.a1 == pytest.approx(1.9685, rel=0.05)
    assert "identified:" in capsys.readouterr().err


def test_cli_invalid_config_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("link: {kind: sim}\nperiod_s: -1\n", encoding="utf-8")
    assert main(["identify", "--config", str(bad), "--in-process"]) == 2
    assert "period_s" in capsys.readouterr().err


def test_cli_in_process_needs_a_sim_plant(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A rig config has no plant to simulate: --in-process says so (exit 2)."""
    rig = tmp_path / "rig.yaml"
    rig.write_text("link: {kind: serial, port: /dev/null}\n", encoding="utf-8")
    assert main(["identify", "--config", str(rig), "--in-process"]) == 2
    assert "link.kind: sim" in capsys.readouterr().err


def test_cli_half_a_geometry_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["identify", "--config", str(BASE), "--in-process", "--bore-mm", "40"]) == 2
    assert "--rod-mm" in capsys.readouterr().err

"""Layering: a rig's config (`link.kind: can` or `serial`) never imports sim_target; the
virtual board's config types are imported when a `sim` link or a `sim:` section is validated.
The control core imports no pydantic."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]


def run_python(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )


@pytest.mark.parametrize("link", ["{kind: can}", "{kind: serial, port: /dev/ttyUSB0}"])
def test_a_rig_config_loads_without_importing_sim_target(link: str, tmp_path: Path) -> None:
    cfg = tmp_path / "rig.yaml"
    cfg.write_text(f"link: {link}\n")
    proc = run_python(f"""
        import sys
        import hydrod.config, hydrod.daemon
        from hydrod.config import load_checked, effective_data
        cfg, _ = load_checked({str(cfg)!r})
        effective_data(cfg)
        hydrod.daemon.build_control(cfg)
        leaked = sorted(m for m in sys.modules if m.split(".")[0] == "sim_target")
        assert not leaked, leaked
    """)
    assert proc.returncode == 0, proc.stderr


def test_the_shipped_rig_config_loads_without_importing_sim_target() -> None:
    proc = run_python("""
        import sys
        from hydrod.config import load_checked
        load_checked("configs/rig.yaml")
        assert "sim_target" not in sys.modules
    """)
    assert proc.returncode == 0, proc.stderr


def test_a_sim_link_imports_the_board_config_when_it_is_validated() -> None:
    proc = run_python("""
        import sys
        from hydrod.config import parse_config
        assert "sim_target" not in sys.modules
        cfg = parse_config({"link": {"kind": "sim"}})
        assert "sim_target.config" in sys.modules
        assert type(cfg.link.board).__name__ == "BoardSettings"
    """)
    assert proc.returncode == 0, proc.stderr


def test_the_control_core_imports_no_pydantic() -> None:
    """hydrod.control stays pure: its settings carry only a plain dict for pydantic to read."""
    proc = run_python("""
        import sys
        import hydrod.control, hydrod.control.params
        from firmware_protocol.scaling import Calibration
        assert "pydantic" not in sys.modules, sorted(m for m in sys.modules if "pydantic" in m)
    """)
    assert proc.returncode == 0, proc.stderr

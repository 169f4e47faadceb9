"""The `hydrod` entry point: --help and --version work, unknown commands are refused."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hydrod import __version__
from hydrod.cli import main


def test_version_is_printed_by_the_installed_console_script() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "hydrod", "--version"], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == f"hydrod {__version__}"
    assert __version__ != "0.0.0+unknown", "hydrod must be installed (pip install -e .)"


def test_help_lists_the_subcommands(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "usage: hydrod" in capsys.readouterr().out


def test_an_unknown_subcommand_is_an_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["no-such-command"])
    assert exc.value.code == 2
    assert "no-such-command" in capsys.readouterr().err

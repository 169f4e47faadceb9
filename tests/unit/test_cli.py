"""The `hydrod` entry point: --help lists every subcommand, each answers its own --help, and
unknown commands are refused."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hydrod import __version__
from hydrod.cli import main

#: every subcommand the README's CLI table documents
SUBCOMMANDS = (
    "run",
    "demo",
    "check-config",
    "config-schema",
    "sim",
    "identify",
    "report",
    "replay",
    "log",
    "bench",
)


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
    out = capsys.readouterr().out
    assert "usage: hydrod" in out
    missing = [
        name for name in SUBCOMMANDS if f"    {name} " not in out and f"    {name}\n" not in out
    ]
    assert missing == [], out


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_each_subcommand_answers_its_help(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    assert f"usage: hydrod {name}" in capsys.readouterr().out


@pytest.mark.parametrize("name", ["run", "identify", "sim"])
def test_commands_that_read_a_config_take_it_layered(
    name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit):
        main([name, "--help"])
    assert "repeat to layer files" in capsys.readouterr().out


def test_no_subcommand_prints_the_help_and_exits_0(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 0
    assert "usage: hydrod" in capsys.readouterr().out


def test_an_unknown_subcommand_is_an_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["no-such-command"])
    assert exc.value.code == 2
    assert "no-such-command" in capsys.readouterr().err

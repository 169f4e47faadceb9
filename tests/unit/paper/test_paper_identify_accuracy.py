"""`hydrod bench identify`: the identification's error against the plant's truth, per seed and
worst over the seeds, for every identified quantity (README quotes the table1 figures)."""

from __future__ import annotations

import pytest

from hydrod.cli import main
from hydrod.paper.identify_accuracy import sweep

TABLE1_QUANTITIES = {"a1", "a2", "pole", "b0", "b1/b0", "f_s+", "f_s-", "f_c+", "f_c-"}


def test_table1_sweep_reports_every_quantity_and_its_worst_error() -> None:
    lines, worst = sweep("table1", "15kg", 1, 0.2)
    assert set(worst) == TABLE1_QUANTITIES
    assert lines[0].startswith("seed 0: ") and lines[-1].startswith("worst |error|: ")
    # README: a1 1.96849, a2 -0.96849, b0 0.21703 for Table 1's 1.9685, -0.9685, 0.2174
    assert worst["pole"] <= 1e-4
    assert worst["b0"] <= 0.005
    assert max(worst[k] for k in ("f_s+", "f_s-", "f_c+", "f_c-")) <= 0.01


def test_cli_prints_the_sweep_and_refuses_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "identify", "--plant", "table1", "--seeds", "1"]) == 0
    captured = capsys.readouterr()
    assert "pole" in captured.out and "worst |error|:" in captured.out
    # progress with its total, on stderr (a JSON record off a tty)
    assert '"progress_done"' in captured.err and '"total": 1.0' in captured.err
    assert '"unit": "seeds"' in captured.err
    assert main(["bench", "identify", "--seeds", "0"]) == 2
    assert "--seeds 0" in capsys.readouterr().err

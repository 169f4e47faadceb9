"""HIL fixtures: every test in tests/hil carries the `hil` marker and gets a `rig` on request."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from harness import Rig

_HERE = Path(__file__).resolve().parent


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # `-m hil` / `-m "not hil"` split the process-level suite from the unit tests.
    for item in items:
        if _HERE in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.hil)


#: Figures HIL tests measured (latencies, counts), printed in the terminal summary.
_FIGURES: list[str] = []


@pytest.fixture(scope="session")
def hil_figures() -> list[str]:
    """Append a line of measured figures; pytest prints them all after the run."""
    return _FIGURES


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    if _FIGURES:
        terminalreporter.section("HIL figures (measured)")
        for line in _FIGURES:
            terminalreporter.write_line(line)


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    """A `harness.Rig` in the test's tmp_path; every process it started is stopped afterwards
    (SIGTERM, then SIGKILL), pass or fail."""
    r = Rig(tmp_path)
    try:
        yield r
    finally:
        r.close()

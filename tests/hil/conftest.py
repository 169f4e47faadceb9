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


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    """A `harness.Rig` in the test's tmp_path; every process it started is stopped afterwards
    (SIGTERM, then SIGKILL), pass or fail."""
    r = Rig(tmp_path)
    try:
        yield r
    finally:
        r.close()

"""`hydrod demo`'s summary says what the loop said: cycles, SAMPLEs received, missed, skipped."""

from __future__ import annotations

import copy
import re
from pathlib import Path

from hydrod.commands.demo import DEMO_CONFIG, summarize
from hydrod.config import parse_config
from hydrod.daemon import run_daemon


def test_summary_counts_are_the_loops_cycles_samples_and_missed(tmp_path: Path) -> None:
    """A short demo-like run with one dropped reply: the summary's cycles, samples and missed
    are the loop's own (its finished line): one cycle without a SAMPLE is a missed cycle, not
    a sample, so samples = cycles - missed - skipped."""
    data = copy.deepcopy(DEMO_CONFIG)
    data["duration_s"] = 4.0
    data["link"]["board"]["faults"] = [{"after_syncs": 10, "fault": {"kind": "drop_replies",
                                                                       "count": 1}}]
    data["logging"] = {"directory": str(tmp_path), "status_line": False}
    outcome = run_daemon(parse_config(data, "test"), configure_logs=False)
    assert outcome.exit_code == 0 and outcome.result is not None
    res = outcome.result
    assert res.missed >= 1 and res.samples == res.cycles - res.missed - res.skipped
    text = summarize(outcome.log_paths)
    match = re.search(r"cycles: (\d+)\s+samples: (\d+)\s+missed: (\d+)\s+skipped: (\d+)", text)
    assert match is not None, text
    assert tuple(int(g) for g in match.groups()) == (res.cycles, res.samples, res.missed,
                                                     res.skipped)

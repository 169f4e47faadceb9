"""`hydrod replay` fails on the first value a log does not reproduce: it names the cycle, the
quantity and both values (repr), and exits 1. A one-ulp change is enough."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from replay_logs import at_cycle, events_of, rewrite, stepped_cycle

from hydrod.cli import main
from hydrod.lifecycle import State
from hydrod.replay import replay


@pytest.fixture()
def run(paper_run: list[Path]) -> list[Path]:
    return paper_run


def ulp_up(name: str) -> Any:
    def change(s: dict[str, Any]) -> None:
        s[name] = math.nextafter(s[name], math.inf)

    return change


def replay_cli(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = main(["replay", str(path)])
    return code, capsys.readouterr().out


def test_the_unaltered_copy_still_matches(run: list[Path], tmp_path: Path) -> None:
    """The rewriter itself changes nothing: the baseline for the specs below."""
    copy = rewrite(run, tmp_path / "copy.mcap")
    assert replay(copy).match


def test_one_ulp_in_w_volts_names_that_cycle_and_quantity(
    run: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    original: dict[str, Any] = {}

    def change(s: dict[str, Any]) -> None:
        original["w"] = s["w_volts"]
        s["w_volts"] = math.nextafter(s["w_volts"], math.inf)

    k = stepped_cycle(run, 17)
    bad = rewrite(run, tmp_path / "w.mcap", sample=at_cycle(k, change))
    code, out = replay_cli(bad, capsys)
    assert code == 1
    assert f"MISMATCH at cycle {k}: w_volts (controller)" in out
    w = original["w"]
    assert f"logged {math.nextafter(w, math.inf)!r}" in out and f"replayed {w!r}" in out
    res = replay(bad)
    assert res.mismatch is not None and res.mismatch.cycle == k
    assert res.mismatch.quantity == "w_volts"
    assert res.mismatch.replayed == w  # the replay reproduces the original, unaltered value


def test_an_altered_telemetry_field_is_named(
    run: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """theta_4 (a friction coefficient estimate) one ulp off."""
    k = stepped_cycle(run, 25)
    bad = rewrite(run, tmp_path / "theta.mcap", sample=at_cycle(k, ulp_up("theta_4")))
    code, out = replay_cli(bad, capsys)
    assert code == 1 and f"MISMATCH at cycle {k}: theta_4 (controller)" in out


def test_the_sign_of_zero_counts(run: list[Path], tmp_path: Path) -> None:
    """Bit patterns, not ==: at the first step x(0) = y(0) after the reset, so e(0) = +0.0;
    a logged -0.0 (equal under ==) is a mismatch."""

    def negate(s: dict[str, Any]) -> None:
        assert s["e_mm"] == 0.0
        s["e_mm"] = -s["e_mm"]

    k = stepped_cycle(run)  # the first step, right after the reset
    res = replay(rewrite(run, tmp_path / "zero.mcap", sample=at_cycle(k, negate)))
    assert res.mismatch is not None and (res.mismatch.cycle, res.mismatch.quantity) == (k, "e_mm")
    assert repr(res.mismatch.logged) == "-0.0" and repr(res.mismatch.replayed) == "0.0"


def test_an_altered_dac_count_is_a_command_mismatch(run: list[Path], tmp_path: Path) -> None:
    def plus_one(s: dict[str, Any]) -> None:
        s["dac_counts"] += 1

    k = stepped_cycle(run, 12)
    res = replay(rewrite(run, tmp_path / "dac.mcap", sample=at_cycle(k, plus_one)))
    assert res.mismatch is not None
    assert (res.mismatch.cycle, res.mismatch.quantity, res.mismatch.stage) == (
        k,
        "dac_counts",
        "command",
    )


def test_a_measurement_that_does_not_follow_from_the_counts_is_named(
    run: list[Path], tmp_path: Path
) -> None:
    """y_mm must be the calibration of encoder_count (the controller's input is checked too)."""
    k = stepped_cycle(run, 9)
    res = replay(rewrite(run, tmp_path / "y.mcap", sample=at_cycle(k, ulp_up("y_mm"))))
    assert res.mismatch is not None
    assert (res.mismatch.cycle, res.mismatch.quantity, res.mismatch.stage) == (
        k,
        "y_mm",
        "estimate",
    )


def test_a_reference_value_off_the_trajectory_is_named(run: list[Path], tmp_path: Path) -> None:
    k = stepped_cycle(run, 30)
    res = replay(rewrite(run, tmp_path / "r.mcap", sample=at_cycle(k, ulp_up("r_mm"))))
    assert res.mismatch is not None
    assert (res.mismatch.cycle, res.mismatch.quantity, res.mismatch.stage) == (
        k,
        "r_mm",
        "reference",
    )


def test_json_output_carries_the_first_mismatch(
    run: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    k = stepped_cycle(run, 5)
    bad = rewrite(run, tmp_path / "w.mcap", sample=at_cycle(k, ulp_up("w_volts")))
    assert main(["replay", str(bad), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    mm = out["first_mismatch"]
    assert out["match"] is False and mm["cycle"] == k and mm["quantity"] == "w_volts"
    assert float(mm["logged"]) == math.nextafter(float(mm["replayed"]), math.inf)
    assert mm["logged_bits"] != mm["replayed_bits"]


def test_a_lost_rearm_event_is_a_loop_state_mismatch(held_run: list[Path], tmp_path: Path) -> None:
    """Without the 'rearmed' event the replayed core stays in FAULT where the log shows it
    running again: the first sample after the re-arm is a host-state mismatch."""
    assert replay(held_run).match
    bad = rewrite(
        held_run, tmp_path / "norearm.mcap", event=lambda e: None if e["kind"] == "rearmed" else e
    )
    res = replay(bad)
    rearm = next(e["cycle"] for e in events_of(held_run) if e["kind"] == "rearmed")
    assert res.mismatch is not None
    assert (res.mismatch.quantity, res.mismatch.stage) == ("host_state", "loop")
    assert (res.mismatch.logged, res.mismatch.replayed) == (State.RUNNING, State.FAULT)
    assert res.mismatch.cycle in (rearm, rearm + 1)  # a reset re-arms before its cycle


def test_estimates_and_diagnostic_state_are_logged_rounded_and_the_command_is_not(
    run: list[Path],
) -> None:
    """The log rounds what the record layout says (display estimates 1e-4, the controller's
    diagnostic state 1e-9, timing 0.1 us) and says so in its schema; y_mm, r_mm and the command
    (u, sigma, w) keep every bit."""
    from replay_logs import samples_of

    from hydrod.cycle import SAMPLE_SCHEMA_NAME
    from hydrod.logs.read import FileInfo, iter_records
    from hydrod.record import DECIMALS_KEYWORD

    samples = [s for s in samples_of(run) if s.get("theta_0") is not None]
    assert samples
    schema = next(
        json.loads(r.data)
        for r in iter_records(run[0], FileInfo(run[0], False, 0))
        if getattr(r, "name", None) == SAMPLE_SCHEMA_NAME and hasattr(r, "encoding")
    )
    rounded = {
        name: prop[DECIMALS_KEYWORD]
        for name, prop in schema["properties"].items()
        if DECIMALS_KEYWORD in prop
    }
    assert {"v_mm_s", "x_mm", "e_mm", "theta_0", "theta_9", "f_c_neg_volts", "lateness_us"} <= set(
        rounded
    )
    assert not {"y_mm", "r_mm", "u_volts", "sigma_volts", "w_volts"} & set(rounded)
    for s in samples:
        for name, decimals in rounded.items():
            if s.get(name) is not None:  # absent: not finite, or not measured in that cycle
                assert s[name] == round(s[name], decimals), (name, s[name])
    # The calibration and the controller give long tails that must survive unrounded.
    for name in ("y_mm", "u_volts", "w_volts"):
        assert any(s[name] != round(s[name], 9) for s in samples), name


@pytest.mark.parametrize(("name", "stage"), [("p_a_bar", "estimate"), ("theta_3", "controller")])
def test_one_ulp_off_a_rounded_value_is_a_mismatch_at_its_stage(
    run: list[Path], tmp_path: Path, name: str, stage: str
) -> None:
    """Replay compares a rounded value (p_a_bar to 1e-4, theta-hat to 1e-9) bit for bit after
    rounding its own the same way: one ulp off the logged one fails."""
    k = stepped_cycle(run, 9)
    res = replay(rewrite(run, tmp_path / f"{name}.mcap", sample=at_cycle(k, ulp_up(name))))
    assert res.mismatch is not None
    assert (res.mismatch.cycle, res.mismatch.quantity, res.mismatch.stage) == (k, name, stage)


@pytest.mark.parametrize("fmt", [None, "1", "4"])
def test_a_log_of_another_format_is_refused_naming_its_version(
    run: list[Path], tmp_path: Path, fmt: str | None, capsys: pytest.CaptureFixture[str]
) -> None:
    """A log of another log format (hydrod before the cycle core logged no `log_format`) is
    refused with exit 2, naming the hydrod version that wrote it and the formats."""

    def refmt(name: str, values: dict[str, str]) -> dict[str, str]:
        if name == "run":
            values = {k: v for k, v in values.items() if k != "log_format"}
            values["hydrod_version"] = "0.1.0"
            if fmt is not None:
                values["log_format"] = fmt
        return values

    old = rewrite(run, tmp_path / "old.mcap", metadata=refmt)
    assert main(["replay", str(old)]) == 2
    err = capsys.readouterr().err
    assert "hydrod 0.1.0" in err and f"log format {fmt or 1}" in err, err
    assert "traceback" not in err.lower()

"""`hydrod replay` fails on the first value a log does not reproduce: it names the cycle, the
quantity and both values (repr), and exits 1. A one-ulp change is enough."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from replay_logs import at_cycle, rewrite, stepped_cycle

from hydrod.cli import main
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
        run: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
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


def test_an_altered_telemetry_field_is_named(run: list[Path], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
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
        k, "dac_counts", "command")


def test_a_measurement_that_does_not_follow_from_the_counts_is_named(
        run: list[Path], tmp_path: Path) -> None:
    """y_mm must be the calibration of encoder_count (the controller's input is checked too)."""
    k = stepped_cycle(run, 9)
    res = replay(rewrite(run, tmp_path / "y.mcap", sample=at_cycle(k, ulp_up("y_mm"))))
    assert res.mismatch is not None
    assert (res.mismatch.cycle, res.mismatch.quantity, res.mismatch.stage) == (
        k, "y_mm", "estimate")


def test_a_reference_value_off_the_trajectory_is_named(run: list[Path], tmp_path: Path) -> None:
    k = stepped_cycle(run, 30)
    res = replay(rewrite(run, tmp_path / "r.mcap", sample=at_cycle(k, ulp_up("r_mm"))))
    assert res.mismatch is not None
    assert (res.mismatch.cycle, res.mismatch.quantity, res.mismatch.stage) == (
        k, "r_mm", "reference")


def test_json_output_carries_the_first_mismatch(run: list[Path], tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    k = stepped_cycle(run, 5)
    bad = rewrite(run, tmp_path / "w.mcap", sample=at_cycle(k, ulp_up("w_volts")))
    assert main(["replay", str(bad), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    mm = out["first_mismatch"]
    assert out["match"] is False and mm["cycle"] == k and mm["quantity"] == "w_volts"
    assert float(mm["logged"]) == math.nextafter(float(mm["replayed"]), math.inf)
    assert mm["logged_bits"] != mm["replayed_bits"]


def test_a_lost_rearm_event_is_a_loop_state_mismatch(held_run: list[Path],
                                                     tmp_path: Path) -> None:
    """Without the 'rearmed' event the log shows the controller running in a hold."""
    assert replay(held_run).match
    bad = rewrite(held_run, tmp_path / "norearm.mcap",
                  event=lambda e: None if e["kind"] == "rearmed" else e)
    res = replay(bad)
    assert res.mismatch is not None and res.mismatch.quantity == "stepped"
    assert "holding" in res.mismatch.detail


def test_estimates_and_diagnostic_state_are_logged_rounded_and_the_command_is_not(
        run: list[Path]) -> None:
    """The log rounds what logged_decimals names (display estimates 1e-4, the controller's
    diagnostic state 1e-9, timing 0.1 us) and says so in its schema; y_mm, r_mm and the command
    (u, sigma, w) keep every bit."""
    from replay_logs import samples_of

    from hydrod.logs.mcap_log import SAMPLE_SCHEMA_NAME, schema_decimals
    from hydrod.logs.read import FileInfo, iter_records
    from hydrod.loop import logged_decimals

    samples = [s for s in samples_of(run) if s["theta_0"] is not None]
    assert samples
    rounded = logged_decimals(list(samples[0]))
    assert {"v_mm_s", "x_mm", "e_mm", "theta_0", "theta_9", "f_c_neg_volts",
            "lateness_us"} <= set(rounded)
    assert not {"y_mm", "r_mm", "u_volts", "sigma_volts", "w_volts"} & set(rounded)
    schema = next(json.loads(r.data) for r in iter_records(run[0], FileInfo(run[0], False, 0))
                  if getattr(r, "name", None) == SAMPLE_SCHEMA_NAME and hasattr(r, "encoding"))
    assert schema_decimals(schema) == rounded
    for s in samples:
        for name, decimals in rounded.items():
            if s[name] is not None:  # null: not finite, or not measured in that cycle
                assert s[name] == round(s[name], decimals), (name, s[name])
    # The calibration and the controller give long tails that must survive unrounded.
    for name in ("y_mm", "u_volts", "w_volts"):
        assert any(s[name] != round(s[name], 9) for s in samples), name


@pytest.mark.parametrize(("name", "stage"), [("p_a_bar", "estimate"),
                                           ("theta_3", "controller")])
def test_one_ulp_off_a_rounded_value_is_a_mismatch_at_its_stage(
        run: list[Path], tmp_path: Path, name: str, stage: str) -> None:
    """Replay compares a rounded value (p_a_bar to 1e-4, theta-hat to 1e-9) bit for bit after
    rounding its own the same way: one ulp off the logged one fails."""
    k = stepped_cycle(run, 9)
    res = replay(rewrite(run, tmp_path / f"{name}.mcap", sample=at_cycle(k, ulp_up(name))))
    assert res.mismatch is not None
    assert (res.mismatch.cycle, res.mismatch.quantity, res.mismatch.stage) == (k, name, stage)


def test_a_log_from_before_the_schema_recorded_its_precision_still_replays(
        tmp_path: Path) -> None:
    """hydrod up to 0fb3103 rounded v_mm_s, p_a_bar, p_b_bar to 1e-4 and nothing else, and its
    sample schema did not say so: such a log is replayed with that rule."""
    from replay_logs import fast_sim_config, held_and_reset_run, rewrite

    from hydrod.logs.mcap_log import DECIMALS_KEYWORD, SAMPLE_SCHEMA_NAME
    from hydrod.replay import LEGACY_DECIMALS

    cfg = fast_sim_config(tmp_path / "runs", duration_s=2.0, safety={"fault_policy": "hold"})
    run = held_and_reset_run(cfg, decimals=LEGACY_DECIMALS)

    def unannotated(name: str, data: bytes) -> bytes:
        if name != SAMPLE_SCHEMA_NAME:
            return data
        schema = json.loads(data)
        for prop in schema["properties"].values():
            prop.pop(DECIMALS_KEYWORD, None)
            prop.pop("description", None)
        return json.dumps(schema).encode()

    old = rewrite(run, tmp_path / "old.mcap", schema=unannotated)
    assert DECIMALS_KEYWORD.encode() not in old.read_bytes()
    res = replay(old)
    assert res.match, res.mismatch


def test_a_log_from_before_the_missed_sample_command_existed_replays_as_hold(
        tmp_path: Path) -> None:
    """hydrod before 54c5e54 held the previous command on a missed sample, and its logged
    config has no safety.missed_sample_command: replay treats it as hold, and a log of today's
    default (null) with the key taken out is then a command mismatch at the missed cycle."""
    from replay_logs import daemon_run, fast_sim_config, rewrite

    def without_key(name: str, values: dict[str, str]) -> dict[str, str]:
        if name == "config":
            data = json.loads(values["json"])
            del data["safety"]["missed_sample_command"]
            yaml = "\n".join(line for line in values["yaml"].splitlines()
                              if "missed_sample_command" not in line)
            values = {**values, "json": json.dumps(data), "yaml": yaml}
        return values

    drop = [{"after_syncs": 8, "fault": {"kind": "drop_replies", "count": 1}}]
    for command, matches in (("hold", True), ("null", False)):
        cfg = fast_sim_config(tmp_path / command, duration_s=2.0, faults=drop,
                              safety={"missed_sample_command": command})
        code, paths = daemon_run(cfg)
        assert code == 0
        old = rewrite(paths, tmp_path / f"{command}-old.mcap", metadata=without_key)
        assert b"missed_sample_command" not in old.read_bytes()
        res = replay(old)
        assert res.match is matches, (command, res.mismatch)
        if not matches:
            assert res.mismatch is not None and res.mismatch.quantity == "dac_counts"

"""`hydrod replay` reproduces real runs bit for bit: the daemon against the virtual board,
clean and through every path of the loop that touches the controller (missed samples, a held
fault and its reset, a board reset with re-arm, a stuck-encoder fault from the command check,
rotated files)."""

from __future__ import annotations

from pathlib import Path

import pytest
from replay_logs import daemon_run, fast_sim_config, samples_of

from hydrod.cli import main
from hydrod.replay import replay


def test_a_real_run_replays_exactly(
    paper_run: list[Path], capsys: pytest.CaptureFixture[str]
) -> None:
    """5 s of the paper's square wave: every cycle's telemetry, w_volts and DAC count match."""
    assert main(["replay", str(paper_run[0])]) == 0
    out = capsys.readouterr().out
    assert "MATCH" in out and "MISMATCH" not in out
    res = replay(paper_run)
    n = len(samples_of(paper_run))
    assert res.match and res.cycles == n >= 45
    assert res.steps == n - res.missed - res.held
    # every telemetry field, the four estimates and r(k) of every step, the command of every cycle
    assert res.values_checked > 30 * res.steps


def test_json_output_is_one_object_with_the_verdict(
    paper_run: list[Path], capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    assert main(["replay", str(paper_run[0]), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["match"] is True and out["first_mismatch"] is None
    assert out["mode"] == "both" and out["truncated"] is False
    assert out["controller_resets"] == 1


def test_missed_samples_are_replayed_as_the_loop_treats_them(rotated_run: list[Path]) -> None:
    """Isolated misses: the controller is not called and the valve is null for that cycle
    (safety.missed_sample_command's default); the next step continues from the last real
    sample, and r(k) keeps counting cycles."""
    res = replay(rotated_run)
    assert res.match, res.mismatch
    assert res.missed >= 3 and res.faults == 0
    samples = samples_of(rotated_run)
    assert all(s["dac_counts"] == 0 for s in samples if s["missed"] == 1)
    assert any(s["dac_counts"] != 0 for s in samples if s["missed"] == 0)


def test_missed_samples_holding_the_command_are_replayed(tmp_path: Path) -> None:
    """safety.missed_sample_command: hold: a missed cycle repeats the previous DAC count."""
    cfg = fast_sim_config(
        tmp_path,
        duration_s=3.0,
        safety={"missed_sample_command": "hold"},
        faults=[{"after_syncs": 8, "fault": {"kind": "drop_replies", "count": 2}}],
    )
    code, paths = daemon_run(cfg)
    assert code == 0
    res = replay(paths)
    assert res.match, res.mismatch
    samples = samples_of(paths)
    held = [k for k, s in enumerate(samples) if s["missed"] == 1]
    assert len(held) >= 2  # the two dropped replies (and any the machine added)
    last_answered = {k: max(j for j in range(k) if samples[j]["missed"] == 0) for k in held}
    for k, j in last_answered.items():
        assert samples[k]["dac_counts"] == samples[j]["dac_counts"]
    assert any(samples[j]["dac_counts"] != 0 for j in last_answered.values())


def test_a_held_fault_and_its_reset_are_replayed(held_run: list[Path]) -> None:
    """hold policy: the valve is null for the hold, a reset re-arms, and the controller
    restarts from the rod's position with its adapted parameters kept."""
    res = replay(held_run)
    assert res.match, res.mismatch
    assert res.faults >= 1 and res.rearms >= 1 and res.resets >= 2
    assert res.held >= 5


def test_a_board_reset_with_auto_rearm_is_replayed(tmp_path: Path) -> None:
    """The board resets; hydrod says HELLO again, re-arms, and the controller is reset."""
    cfg = fast_sim_config(
        tmp_path, duration_s=3.0, faults=[{"after_syncs": 12, "fault": {"kind": "board_reset"}}]
    )
    cfg = cfg.model_copy(
        update={
            "link": cfg.link.model_copy(
                update={"reconnect": cfg.link.reconnect.model_copy(update={"auto_rearm": True})}
            )
        }
    )
    code, paths = daemon_run(cfg)
    assert code == 0
    res = replay(paths)
    assert res.match, res.mismatch
    assert res.rearms == 1 and res.resets == 2


def test_a_fault_from_the_command_check_is_replayed(tmp_path: Path) -> None:
    """A 5 µm demand (5 counts: outside the controller's rest hold, which nulls the
    compensation only within a count of target) against static friction: the compensation
    cannot move the rod at once, the encoder stays put with |w| >= 0.3 V, and the 5th such
    cycle is SENSOR_STUCK (exit 1). The replay re-runs the stuck check and reproduces the
    fault code and the null."""
    cfg = fast_sim_config(
        tmp_path,
        duration_s=3.0,
        reference={"kind": "square", "amplitude_mm": 0.005, "period_s": 20.0},
        safety={"sensor_stuck_cycles": 5, "sensor_stuck_volts": 0.3},
    )
    code, paths = daemon_run(cfg)
    assert code == 1
    res = replay(paths)
    assert res.match, res.mismatch
    last = samples_of(paths)[-1]
    assert last["fault_code"] == 6 and last["dac_counts"] == 0 and last["w_volts"] is not None


def test_pid_mode_replays_exactly(tmp_path: Path) -> None:
    cfg = fast_sim_config(tmp_path, duration_s=2.0, controller={"mode": "pid"})
    code, paths = daemon_run(cfg)
    assert code == 0
    res = replay(paths)
    assert res.match and res.mode == "pid", res.mismatch


def test_a_rotated_run_replays_across_its_files(
    rotated_run: list[Path], capsys: pytest.CaptureFixture[str]
) -> None:
    """Files rotated every ~8 kB: given in order (or as their directory) they replay exactly."""
    assert main(["replay", *map(str, rotated_run)]) == 0
    assert main(["replay", str(rotated_run[0].parent)]) == 0
    res = replay(rotated_run)
    assert res.match and res.cycles == len(samples_of(rotated_run))

"""Adversarial HIL: a hostile third process on the rig's bus, against `hydrod run` and the
virtual board (`hydrod sim`), all three separate processes on one udp_multicast ff11:: group
and private port (harness.Rig), and a passive python-can listener beside them.

The scenarios and the verdict every one of them must pass are in adversary.py (its docstring
lists the checks: the expected fault or refusal, the valve null within one period of the
detection in the log and on the board, the log complete to the fault, nothing applied from the
foreigner). Each test here adds what is particular to its attack. One arena (attacker process
and listener) serves the module; every scenario gets a fresh board and daemon, run once and
shared by the tests that judge it. The measured figures are printed in pytest's terminal
summary ("HIL figures"); bench/attacks.py runs the same scenarios N times for the table in
README's safety section.

The four gaps this suite found (issue 17; docs/safety.md "Gaps found") are fixed: their
tests, once strict xfail, now assert the fixed behaviour.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
from adversary import (
    BY_NAME,
    PERIOD_S,
    Arena,
    Outcome,
    acks_for,
    arena_at,
    session_answers,
)

from firmware_protocol import (
    CommandMsg,
    CommandResult,
    FaultCode,
    Hello,
    SessionResult,
    Sync,
    ValveCmd,
)
from hydrod.daemon import EXIT_BOARD, EXIT_OK

Outcomes = Callable[[str], Outcome]
#: The design's bound on detection: a frame is heard in the cycle it arrives in or the next
#: (PROTOCOL §16; the daemon reads the bus once per cycle), but a SAMPLE forged in the
#: microseconds between the read before SYNC and the SYNC is taken as that cycle's answer and
#: caught one later (docs/safety.md, still open): 2. Counted in logged cycles, not time.
MAX_PERIODS = 2


@pytest.fixture(scope="module")
def outcomes(
    tmp_path_factory: pytest.TempPathFactory, hil_figures: list[str]
) -> Iterator[Outcomes]:
    """Run a scenario of adversary.SCENARIOS by name, once per module; its Outcome."""
    done: dict[str, Outcome] = {}
    with arena_at(tmp_path_factory.mktemp("adversarial")) as arena:

        def get(name: str) -> Outcome:
            if name not in done:
                done[name] = run(arena, name)
                hil_figures.append("adversarial: " + done[name].summary())
            return done[name]

        yield get


def run(arena: Arena, name: str) -> Outcome:
    return arena.run(BY_NAME[name])


def attack_frames(o: Outcome, what: str) -> list[dict[str, Any]]:
    return [s for s in o.attack_sent if s["what"] == what]


def assert_detected_within_the_design(o: Outcome) -> None:
    periods = o.detection_periods
    assert periods is not None and 0 <= periods <= MAX_PERIODS, (periods, o.summary())


# ---- foreign commands -------------------------------------------------------------------------


def test_a_valve_cmd_of_another_session_is_ignored_by_the_board_and_faults_hydrod(
    outcomes: Outcomes,
) -> None:
    """A node answering every SYNC with VALVE_CMD(seq, +10 V) under its own session: the board
    ignores every one (counted foreign, never valid, its DAC never held the value); hydrod hears
    a command it did not send and latches FOREIGN_COMMANDER, nulling the valve in that very
    cycle; the run stops with exit 1 and a complete log."""
    o = outcomes("valve_own")
    o.verdict()
    assert o.detected_as() == "FOREIGN_COMMANDER"
    sent = attack_frames(o, "valve")
    assert sent and all(s["session"] != o.session and s["dac"] == 2047 for s in sent)
    assert o.status_after["foreign_frames"] == len(sent)  # each one refused, none applied
    assert_detected_within_the_design(o)


def test_a_valve_cmd_under_a_copied_session_is_overridden_within_the_period(
    outcomes: Outcomes,
) -> None:
    """The same with the owner's session copied from the bus: the board cannot tell it from
    the owner's and applies the first command of the period (PROTOCOL §16). hydrod hears a
    command of its session it did not send (FOREIGN_COMMANDER) and nulls in that cycle, or its
    own command conflicts on the board (CONFLICTING_COMMANDER): either way the foreign value
    stood on the DAC less than one period, and the valve is null."""
    o = outcomes("valve_copy")
    o.verdict()
    sent = attack_frames(o, "valve")
    assert sent and all(s["session"] == o.session for s in sent)
    exposure = o.foreign_exposure_ms()
    assert exposure and all(0 <= ms < PERIOD_S * 1e3 for ms in exposure), exposure
    assert o.status_after["fault"] in ("NONE", "CONFLICTING_COMMANDER"), o.status_after
    assert_detected_within_the_design(o)


@pytest.mark.parametrize("name", ["disarm_own", "disarm_copy", "arm_copy", "reset_fault_copy"])
def test_a_foreign_command_faults_hydrod_with_the_valve_null(outcomes: Outcomes, name: str) -> None:
    """DISARM (under the attacker's own session, and the owner's), ARM and RESET_FAULT (the
    owner's session): hydrod hears a COMMAND it did not send and latches FOREIGN_COMMANDER; the
    board refuses the foreign session's (REFUSED_NOT_OWNER) and the owner's copy can only make
    it safer (DISARM), or changes nothing (ARM while armed, RESET_FAULT without a fault)."""
    o = outcomes(name)
    o.verdict()
    assert o.detected_as() == "FOREIGN_COMMANDER"
    (sent,) = attack_frames(o, "command")
    heard = [
        h.msg
        for h in o.heard
        if isinstance(h.msg, CommandMsg)
        and h.msg.command.name == sent["command"]
        and h.msg.session == sent["session"]
    ]
    assert heard, "the listener never heard the attack"
    if name == "disarm_own":
        acks = acks_for(o.heard, sent["session"])
        assert [a.result for a in acks] == [CommandResult.REFUSED_NOT_OWNER], acks
    assert_detected_within_the_design(o)


def test_a_board_armed_by_another_node_while_hydrod_holds_is_disarmed_again(
    outcomes: Outcomes,
) -> None:
    """The issue's case (a DISARM, then a re-ARM, from another node), with `fault_policy:
    hold`: the DISARM is FOREIGN_COMMANDER at once; the board the attacker then arms is seen
    ARMED in the next SAMPLE and disarmed again (`board_armed_unexpectedly`), the valve null
    throughout: nothing the controller computed is applied, every command after the fault is
    the null. The run ends at its duration with the fault still latched (exit 1)."""
    o = outcomes("rearm_while_held")
    o.verdict()
    assert o.finished["reason"] == "duration", o.finished
    commands = attack_frames(o, "command")
    assert [c["command"] for c in commands] == ["DISARM", "ARM"], commands
    assert any(e["kind"] == "board_armed_unexpectedly" for e in o.run.events), o.run.events
    t_arm = int(commands[1]["t_ns"])
    ours = [
        (h.t_mono_ns, h.msg.command.name)
        for h in o.heard
        if isinstance(h.msg, CommandMsg) and h.msg.session == o.session and h.t_mono_ns > t_arm
    ]
    assert ours and ours[0][1] == "ARM" and "DISARM" in [c for _, c in ours[1:]], ours
    # Armed (at 0 V) only until the next SAMPLE told hydrod: never a period more than that.
    armed = [p for p in o.polls if p.state == "ARMED" and p.t_ns > t_arm]
    assert armed, "the foreign ARM never armed the board: the scenario proves nothing"
    assert all(p.t_ns - t_arm < 3 * PERIOD_S * 1e9 for p in armed), armed[-1]
    assert all(p.valve_volts == 0.0 for p in o.polls if p.t_ns > t_arm), "not null"
    assert_detected_within_the_design(o)


def test_a_spoofed_board_fault_frame_stops_hydrod_safely(outcomes: Outcomes) -> None:
    """A FAULT frame the board never sent (OVER_PRESSURE): hydrod cannot tell it from the
    board's and stops on it, BOARD_FAULT with the frame's code and the valve null. The board
    itself latched nothing: the forgery can stop the run, never move the valve."""
    o = outcomes("fault_frame")
    o.verdict()
    assert o.status_after["fault"] == "NONE", o.status_after
    assert not o.board.named("fault_latched")
    assert_detected_within_the_design(o)


# ---- spoofed samples --------------------------------------------------------------------------


def test_a_sample_replayed_with_the_current_seq_is_a_duplicate_sample_fault(
    outcomes: Outcomes,
) -> None:
    """An exact copy of the board's SAMPLE, sent right after it (a second responder, or a
    replay): DUPLICATE_SAMPLE at the next read, valve null."""
    o = outcomes("sample_copy")
    o.verdict()
    assert_detected_within_the_design(o)


def test_an_old_sample_replayed_ahead_of_the_sync_is_caught_on_its_own_cycle(
    outcomes: Outcomes,
) -> None:
    """The board's SAMPLE of 10 periods ago with the next SYNC's seq, on the bus before that
    SYNC: the daemon reads it before it sends that SYNC (DUPLICATE_SAMPLE), and its latch clock
    went backwards (BOARD_RESTARTED): that cycle's record holds it, the controller never runs
    on it, that cycle's command is the null. Landing before the board's answer to the current
    SYNC, it is a SAMPLE for a SYNC not sent: SEQUENCE in the current cycle, valve null."""
    o = outcomes("sample_replay_old")
    o.verdict()
    (sent,) = attack_frames(o, "sample")
    k = o.fault_index
    assert k is not None and o.column("dac_counts")[k] == 0
    f = o.fault
    assert f is not None
    if f["reason"] == "SEQUENCE":
        assert o.detection_periods == 0
    else:
        assert int(o.column("t_board_us")[k]) == sent["board_time_us"]
        assert o.detection_periods == 1


def test_a_forged_sample_ahead_of_the_sync_is_a_duplicate_sample_fault(outcomes: Outcomes) -> None:
    """A plausible SAMPLE (the board's last values, its clock one period on) for the next seq,
    on the bus before that SYNC: hydrod reads what is waiting before it sends a SYNC, so it is
    DUPLICATE_SAMPLE in that very cycle, valve null."""
    o = outcomes("sample_forged")
    o.verdict()
    assert_detected_within_the_design(o)


def test_a_forged_sample_is_never_used_by_the_controller(outcomes: Outcomes) -> None:
    """Nothing from the foreigner is applied: the cycle that received the forged SAMPLE must
    not command the valve from it (its command null, a fault latched)."""
    o = outcomes("sample_forged")
    (sent,) = attack_frames(o, "sample")
    (used,) = np.nonzero(o.column("t_board_us") == sent["board_time_us"])
    assert used.size == 1, "the forged SAMPLE is not in the log"
    k = int(used[0])
    assert o.column("fault_code")[k] != 0 and o.column("dac_counts")[k] == 0, (
        f"cycle {k} commanded {int(o.column('dac_counts')[k])} counts computed from the "
        f"forged SAMPLE (encoder {sent['encoder_count']})"
    )


# ---- the board itself ----------------------------------------------------------------------


def test_a_board_restarted_within_the_missed_sample_budget_is_a_fault_not_rearmed(
    outcomes: Outcomes,
) -> None:
    """The board resets mid-run and answers the very next SYNC (from BOOT: no SAMPLE is
    missed): hydrod latches BOARD_FAULT (BOARD_RESET) from its FAULT frame, nulls the valve and
    does not re-arm (default policy); the board stays in BOOT at 0 V, and the commands that
    reached it after the reset (nobody owns it) were refused."""
    o = outcomes("board_reset")
    o.verdict()
    assert o.status_after["state"] == "BOOT", o.status_after
    arms = [
        h.msg
        for h in o.heard
        if isinstance(h.msg, CommandMsg)
        and h.msg.session == o.session
        and h.msg.command.name == "ARM"
    ]
    assert len(arms) == 1
    assert o.status_after["foreign_frames"] >= 1  # its null after the reset, refused
    assert_detected_within_the_design(o)


# ---- noise ------------------------------------------------------------------------------------


def assert_counted(counted: int, addressed: int, who: str) -> None:
    """Every bad frame addressed to `who` counted, and nothing else: never more (a valid frame
    counted as bad, or one counted twice); fewer only by what the kernel may drop from a
    stalled process's receive queue on a loaded machine (at most 5 %)."""
    assert 0.95 * addressed <= counted <= addressed, f"{who} counted {counted} of {addressed}"


def test_random_frames_at_1khz_are_counted_and_change_nothing(outcomes: Outcomes) -> None:
    """2 s of random invalid frames at 1 kHz (random ids, DLCs, data, extended, remote and FD
    frames, junk datagrams; a third on the board's ids, always malformed there, none on its
    host-direction ids) during a run: no crash, no fault, nothing missed beyond the budget;
    each receiver counts the bad frames addressed to it and nothing else (the board: the junk
    datagrams; hydrod: those and the malformed board-direction frames), and the run ends
    clean."""
    o = outcomes("random_1khz")
    o.verdict()
    f = o.flood
    assert sum(f.values()) >= 1500 and f.get("node_board", 0) > 100 and not f.get("node_host")
    assert_counted(
        o.status_after["link_errors"] - o.status_before["link_errors"], f["datagram"], "the board"
    )
    assert_counted(
        max(t["link_errors"] for t in o.run.timing), f["datagram"] + f["node_board"], "hydrod"
    )
    missed = o.column("missed")
    assert o.finished["missed"] == int(missed.sum()) <= 0.05 * missed.size


def test_random_host_direction_frames_are_counted_by_the_board_and_change_nothing_on_it(
    outcomes: Outcomes,
) -> None:
    """The same flood, also malformed frames on the board's host-direction ids: the board
    drops and counts each (the junk datagrams and those), applies nothing, and its DAC only
    ever held the daemon's commands."""
    o = outcomes("random_1khz_host_ids")
    f = o.flood
    assert f.get("node_host", 0) > 100
    assert_counted(
        o.status_after["link_errors"] - o.status_before["link_errors"],
        f["datagram"] + f["node_host"],
        "the board",
    )
    o.check_log()
    o.check_nothing_foreign_applied()
    assert o.status_after["stale_cmds"] == 0


def test_random_host_direction_frames_do_not_fault_hydrod(outcomes: Outcomes) -> None:
    """No fault unless a frame is a valid command: malformed frames are counted, not obeyed."""
    o = outcomes("random_1khz_host_ids")
    o.verdict()


# ---- a second host ----------------------------------------------------------------------------


def test_a_second_daemon_is_refused_at_hello_naming_the_owner_without_disarming(
    outcomes: Outcomes,
) -> None:
    """A second `hydrod run` pointed at the board in use: the board answers its HELLO with
    SESSION REFUSED_IN_USE naming the owner's session and its state (ARMED: the refusal
    changed nothing); the second daemon exits 3 with a message naming that session, sends
    nothing but HELLO (no ARM, DISARM, SYNC or VALVE_CMD) and opens no log."""
    o = outcomes("second_daemon")
    second = o.second
    assert second is not None and second.returncode == EXIT_BOARD, second.tail()
    (refused,) = second.named("board_in_use")
    assert refused["owner_session"] == o.session, (refused, o.session)
    assert f"session {o.session:#06x}" in second.stderr
    answers = session_answers(o.heard, SessionResult.REFUSED_IN_USE)
    assert answers, "no SESSION REFUSED_IN_USE on the bus"
    theirs = answers[0][1].session
    assert all(s.owner == o.session and s.state.name == "ARMED" for _, s in answers), answers
    frames = [
        type(h.msg)
        for h in o.heard
        if getattr(h.msg, "session", None) == theirs
        and isinstance(h.msg, CommandMsg | Sync | ValveCmd | Hello)
    ]
    assert frames and set(frames) == {Hello}, frames
    assert o.second_log_dir is not None and not list(o.second_log_dir.glob("*.mcap"))
    o.check_nothing_foreign_applied()


def test_a_second_daemon_leaves_the_first_run_untouched(outcomes: Outcomes) -> None:
    """The first run goes on as if nothing happened: no fault, exit 0 at its duration, the
    board armed throughout until that run's own stop."""
    o = outcomes("second_daemon")
    o.verdict()
    assert o.exit_code == EXIT_OK
    armed_until = o.t_command_ns(int(o.column("cycle").size) - 1)
    assert all(p.state == "ARMED" for p in o.polls if o.t_attack_ns <= p.t_ns < armed_until)


def test_a_forced_take_over_stops_the_first_daemon_with_the_valve_null(outcomes: Outcomes) -> None:
    """`hydrod run --take-over` on the board in use: the board hands it the session
    (TAKEN_OVER_FORCED, disarming the board under the first daemon), which the second logs
    with the session it took the board from; the first daemon stops on it with the valve null
    and a complete log; the board ends disarmed at 0 V."""
    o = outcomes("take_over")
    o.verdict()
    second = o.second
    assert second is not None and second.returncode is not None, "the second never ended"
    (taken,) = second.named("session_taken_over")
    assert taken["how"] == "TAKEN_OVER_FORCED" and taken["previous_session"] == o.session
    answers = session_answers(o.heard, SessionResult.TAKEN_OVER_FORCED)
    assert len(answers) == 1 and answers[0][1].previous == o.session, answers
    assert_detected_within_the_design(o)
    assert o.status_after["fault"] == FaultCode.NONE.name, o.status_after


def test_a_forced_take_over_then_runs_its_duration(outcomes: Outcomes) -> None:
    """The operator who forced the take-over gets the board: the second run ends clean."""
    o = outcomes("take_over")
    second = o.second
    assert second is not None and second.returncode == EXIT_OK, second.tail()
    assert not second.named("fault"), second.named("fault")

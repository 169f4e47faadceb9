"""Specification of one sweep run (hydrod/sweep/run.py): the plant behind the lockstep virtual
board, the daemon's controller stack in between, the board's measurement chain on the way."""

from __future__ import annotations

from typing import Any

from hydrod.control import make_controller
from hydrod.daemon import controller_params
from hydrod.sweep.run import RunSpec, config_of, run_variant

CONFIG: dict[str, Any] = {
    "period_s": 0.1,
    "link": {"kind": "sim", "board": {"y0_mm": 100.0, "plant": {"name": "table1"}}},
    "controller": {"mode": "both", "initial_relative_error": 0.4},
}
SQUARE = {"kind": "square", "amplitude_mm": 5.0, "period_s": 10.0}


def spec(config: dict[str, Any] | None = None, **kw: Any) -> RunSpec:
    return RunSpec(
        "v",
        "c",
        config or CONFIG,
        kw.pop("reference", SQUARE),
        kw.pop("d", 20.0),
        keep_trace=True,
        **kw,
    )


def test_a_run_is_deterministic_and_measures_in_encoder_counts() -> None:
    a, b = run_variant(spec()), run_variant(spec())
    assert a.error is None and a.trace is not None and b.trace is not None
    assert a.trace == b.trace and a.metrics == b.metrics
    counts = [y / 0.001 for y in a.trace["y_mm"]]
    assert all(abs(c - round(c)) < 1e-6 for c in counts)  # the board's encoder
    assert a.trace["r_mm"][0] == 105.0  # relative to where the rod started (100 mm)
    assert a.metrics is not None and a.metrics.cycles == 200


def test_the_commands_are_the_daemons_controller_on_the_measured_samples() -> None:
    """Replaying the run's (r, y) through the controller the daemon builds for the config
    gives the run's commands exactly: the run drives that controller (through the daemon's
    cycle core) and nothing else."""
    result = run_variant(spec())
    assert result.trace is not None
    controller = make_controller(controller_params(config_of(spec())))
    ys, rs = result.trace["y_mm"], result.trace["r_mm"]
    controller.reset(ys[0])
    replay = [controller.step(r, y) for r, y in zip(rs, ys, strict=True)]
    assert replay == result.trace["w_volts"]
    # and the board got them as DAC counts (12 bit, +-10 V)
    cal = config_of(spec()).calibration.to_calibration()
    assert result.trace["w_applied_volts"] == [
        cal.dac_to_volts(cal.volts_to_dac(w)) for w in replay
    ]


def test_the_board_runs_in_lockstep_whatever_the_config_says() -> None:
    realtime = {
        **CONFIG,
        "link": {"kind": "sim", "board": {**CONFIG["link"]["board"], "timing": "realtime"}},
    }
    assert config_of(spec(realtime)).link.board.timing == "lockstep"  # type: ignore[union-attr]
    assert run_variant(spec(realtime)).trace == run_variant(spec()).trace


def test_a_bad_spec_is_a_result_with_its_error_not_an_exception() -> None:
    bad_plant = {
        **CONFIG,
        "link": {"kind": "sim", "board": {"plant": {"name": "table1", "frictoin": 1}}},
    }
    r = run_variant(spec(bad_plant))
    assert r.metrics is None and r.error is not None and "frictoin" in r.error
    r = run_variant(spec({**CONFIG, "link": {"kind": "can"}}))
    assert r.error is not None and "link.kind must be 'sim'" in r.error
    r = run_variant(spec(reference={"kind": "trapezoid", "ramp_s": -1.0}))
    assert r.error is not None and "ramp_s" in r.error
    r = run_variant(spec(feedforward={"ff1_v_s_per_mm": -1.0}))
    assert r.error is not None and "feedforward.ff1_v_s_per_mm" in r.error

"""The socket protocol's requests, the experiments they name, and what a reload may change."""

from __future__ import annotations

import json
import math
from typing import Any

import pytest

from hydrod.config import ConfigError, HydrodConfig, parse_config
from hydrod.lifecycle import Command
from hydrod.service.engine import reload_problems
from hydrod.service.experiments import (
    ExperimentError,
    check_experiments,
    explicit_estimates,
    parse_sets,
    reference_with,
    resolve,
)
from hydrod.service.protocol import BadRequestError, encode, parse_request


def config(**extra: Any) -> HydrodConfig:
    data: dict[str, Any] = {
        "link": {"kind": "sim"},
        "controller": {"mode": "both"},
        "reference": {"kind": "square", "amplitude_mm": 20.0, "period_s": 20.0},
        "experiments": {
            "sweep": {
                "reference": {"kind": "sine", "amplitude_mm": 5.0},
                "mode": "pid",
                "duration_s": 30,
                "controller": {"pid": {"kp_v_per_mm": 3.0}},
            },
        },
    }
    data.update(extra)
    return parse_config(data, "test")


# ---- protocol -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("line", "reason"),
    [
        ("not json", "not JSON"),
        ("[1, 2]", "a request is a JSON object with a `cmd`"),
        ('{"cmd": "launch"}', "unknown cmd 'launch' (known: status, watch"),
        ('{"cmd": "start"}', "start needs `experiment`"),
        ('{"cmd": "mode", "mode": "fuzzy"}', "mode 'fuzzy': must be one of pid, none"),
        ('{"cmd": "reference"}', "reference needs `set`"),
        ('{"cmd": "watch", "interval_s": 0}', "interval_s 0: must be a number in [0.05, 60]"),
        ('{"cmd": "start", "experiment": "x", "set": 5}', "`set` must be a list"),
    ],
)
def test_a_bad_request_is_named(line: str, reason: str) -> None:
    with pytest.raises(BadRequestError) as info:
        parse_request(line)
    assert str(info.value).startswith(reason), str(info.value)


def test_requests_parse_to_their_command_and_arguments() -> None:
    r = parse_request('{"cmd": "start", "experiment": "sweep", "set": ["duration_s=5"], "id": 7}')
    assert (r.command, r.experiment, r.sets, r.id) == (Command.START, "sweep", ("duration_s=5",), 7)
    r = parse_request('{"cmd": "start", "experiment": "sweep", "set": {"duration_s": 5}}')
    assert r.sets == ("duration_s=5",)
    assert parse_request('{"cmd": "mode", "mode": "pid"}').mode == "pid"
    assert parse_request('{"cmd": "reset-fault"}').command is Command.RESET_FAULT


def test_an_answer_is_one_json_line_without_nan() -> None:
    """One line of JSON; a missing value is null (every key is there for a client)."""
    line = encode({"ok": True, "state": "IDLE", "status": {"y_mm": math.nan, "e": [math.inf]}})
    assert line.endswith(b"\n") and line.count(b"\n") == 1
    assert json.loads(line) == {"ok": True, "state": "IDLE", "status": {"y_mm": None, "e": [None]}}


# ---- experiments ----------------------------------------------------------------------------


def test_the_default_experiment_is_the_top_level() -> None:
    r = resolve(config(), "default")
    assert r.cfg.reference.kind == "square" and r.cfg.controller.mode == "both"
    assert r.cfg.duration_s is None


def test_an_experiment_is_run_with_its_effective_config() -> None:
    r = resolve(config(), "sweep")
    assert r.cfg.reference.kind == "sine" and r.cfg.controller.mode == "pid"
    assert r.cfg.controller.pid.kp_v_per_mm == 3.0
    assert r.cfg.controller.pid.ki_v_per_mm_s == 0.2  # the rest of the section stays
    assert r.cfg.duration_s == 30


def test_overrides_set_keys_of_the_experiment() -> None:
    sets = parse_sets(["reference.amplitude_mm=7.5", "mode=static", "estimates=fresh", "then=idle"])
    r = resolve(config(), "sweep", sets)
    assert r.cfg.reference.amplitude_mm == 7.5  # type: ignore[union-attr]
    assert r.cfg.controller.mode == "static"
    assert r.definition.estimates == "fresh" and r.then.name == "IDLE"
    assert r.overrides == {
        "reference.amplitude_mm": 7.5,
        "mode": "static",
        "estimates": "fresh",
        "then": "idle",
    }


def test_another_reference_kind_starts_from_its_own_keys() -> None:
    r = resolve(config(), "default", parse_sets(["reference.kind=step", "reference.final_mm=4"]))
    assert r.cfg.reference.kind == "step" and r.cfg.reference.final_mm == 4  # type: ignore


@pytest.mark.parametrize(
    ("sets", "error"),
    [
        (
            ["reference.amplitude_mm=abc"],
            "--set reference.amplitude_mm: 'abc' — input should be a valid number",
        ),
        (["mode=fuzzy"], "--set mode: 'fuzzy' — must be one of 'pid', 'none'"),
        (["estimates=maybe"], "--set estimates: 'maybe' — must be carry, fresh or a mapping"),
        (["duration_s=-1"], "--set duration_s: -1 — must be > 0"),
        (["colour=blue"], "--set colour: 'blue' — unknown key"),
        (["controller.pid.kp_v_per_mm=-1"], "experiments.sweep.controller.pid.kp_v_per_mm: -1"),
    ],
)
def test_a_bad_override_is_refused_naming_it(sets: list[str], error: str) -> None:
    with pytest.raises(ExperimentError) as info:
        resolve(config(), "sweep", parse_sets(sets))
    assert any(e.startswith(error) for e in info.value.errors), info.value.errors


def test_an_unknown_experiment_lists_the_known_ones() -> None:
    with pytest.raises(
        ExperimentError, match="no experiment 'swep'; the config has: default, sweep"
    ):
        resolve(config(), "swep")


def test_malformed_sets_are_named() -> None:
    with pytest.raises(ExperimentError, match="--set 'amplitude': expected key=value"):
        parse_sets(["amplitude"])


def test_check_config_names_a_bad_experiment_under_its_name() -> None:
    cfg = config(experiments={"slow": {"controller": {"pid": {"tf_s": -2}}}})
    errors = check_experiments(cfg)
    assert errors and errors[0].startswith("experiments.slow.controller.pid.tf_s: -2"), errors
    with pytest.raises(ConfigError) as info:
        config(experiments={"two words": {}, "x": {"controller": {"mode": "pid"}}})
    text = "\n".join(info.value.errors)
    assert "experiments.two words.[key]: 'two words'" in text
    assert "experiments.x.controller: " in text and "set the experiment's `mode`" in text


def test_explicit_start_estimates_are_exact() -> None:
    cfg = config()
    r = resolve(
        cfg,
        "default",
        parse_sets(
            [
                "estimates={nominal: {a1: 1.9, a2: -0.9, "
                "b0: 0.25, b1: 0.005}, friction: {f_s_pos_volts: "
                "1.5}}"
            ]
        ),
    )
    est = r.definition.estimates
    assert not isinstance(est, str)
    e = explicit_estimates(est, r.cfg)
    assert e.alpha == (1 / 0.25, -0.9 / 0.25, -0.005 / 0.25)
    assert e.friction == (1.5, 0.6, 0.5, 0.3)


def test_a_reference_change_keeps_the_other_keys_or_starts_a_new_kind() -> None:
    cfg = resolve(config(), "default").cfg
    same = reference_with(cfg, {"amplitude_mm": 5})
    assert same.reference.kind == "square" and same.reference.amplitude_mm == 5  # type: ignore
    assert same.reference.period_s == 20.0  # type: ignore[union-attr]
    other = reference_with(cfg, {"kind": "sine", "period_s": 8})
    assert other.reference.kind == "sine" and other.reference.amplitude_mm == 10.0  # type: ignore
    with pytest.raises(ExperimentError, match=r"reference\.start_high"):
        reference_with(cfg, {"kind": "sine", "start_high": True})


# ---- reload ---------------------------------------------------------------------------------


def test_a_reload_may_change_gains_experiments_and_tighten_limits() -> None:
    old = config()
    new = config(
        experiments={"new": {}},
        safety={"position_max_mm": 150.0},
        controller={"mode": "both", "pid": {"kp_v_per_mm": 4.0}},
    )
    assert reload_problems(old, new) == []


@pytest.mark.parametrize(
    ("change", "named"),
    [
        ({"period_s": 0.05}, "period_s: changed: cannot change live"),
        ({"link": {"kind": "serial", "port": "/dev/ttyS0"}}, "link: changed: cannot change live"),
        (
            {"safety": {"position_max_mm": 178.0}},
            "safety.position_max_mm: 175.0 -> 178.0 loosens a limit",
        ),
        (
            {"safety": {"missed_sample_command": "hold"}},
            "safety.missed_sample_command: null -> hold",
        ),
        ({"service": {"socket": "/tmp/other.sock"}}, "service.socket: changed"),
        ({"logging": {"directory": "/tmp/elsewhere"}}, "logging.directory: changed"),
    ],
)
def test_a_reload_refuses_what_cannot_change_live(change: dict[str, Any], named: str) -> None:
    problems = reload_problems(config(), config(**change))
    assert any(p.startswith(named) for p in problems), problems

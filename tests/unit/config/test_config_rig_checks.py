"""What a run needs beyond a valid file: soft limits with room to stop before the end stops,
and a reference the rig can follow. `check-config` and `hydrod run` refuse what fails here
(exit 2, the field named); a relative reference whose start the file does not know gets a
warning naming the start positions that would take it outside the soft limits."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from hydrod.cli import main as cli_main
from hydrod.config import ConfigError, load_checked, parse_config, rig_checks

CAN: dict[str, Any] = {"kind": "can"}
SIM: dict[str, Any] = {"kind": "sim", "board": {"y0_mm": 100.0}}


def checks(data: dict[str, Any]) -> tuple[list[str], list[str]]:
    out = rig_checks(parse_config(data))
    return [i.text() for i in out.errors], out.warnings


def test_the_defaults_pass() -> None:
    errors, warnings = checks({"link": SIM})
    assert errors == [] and warnings == []


@pytest.mark.parametrize(
    ("safety", "expected"),
    [
        (
            {"position_min_mm": 5.0},
            "safety.position_min_mm: 5.0 — 5 mm from the end stop at 0 mm: "
            "less than the 25 mm a rod at safety.max_speed_mm_s (250 mm/s) travels in one period",
        ),
        (
            {"position_max_mm": 195.0},
            "safety.position_max_mm: 195.0 — 5 mm from the end stop at 200 mm: less than the 25 mm",
        ),
        (
            {"position_max_mm": 210.0},
            "safety.position_max_mm: 210.0 — beyond the end stop at the stroke (200 mm)",
        ),
        (
            {"position_min_mm": 15.0, "max_speed_mm_s": 200.0},
            "15 mm from the end stop at 0 mm: less than the 20 mm",
        ),
    ],
)
def test_a_soft_limit_closer_to_a_stop_than_one_period_at_top_speed_is_refused(
    safety: dict[str, Any], expected: str
) -> None:
    errors, _ = checks({"link": CAN, "safety": safety})
    assert any(expected in e for e in errors), errors


def test_the_margin_scales_with_the_period_and_the_stroke() -> None:
    """At 20 Hz a rod at 250 mm/s moves 12.5 mm per period; the stroke is the rig's."""
    assert (
        checks(
            {
                "link": CAN,
                "period_s": 0.05,
                "safety": {"position_min_mm": 12.5, "position_max_mm": 187.5},
            }
        )[0]
        == []
    )
    assert checks({"link": CAN, "safety": {"stroke_mm": 300, "position_max_mm": 275}})[0] == []
    assert checks({"link": CAN, "safety": {"stroke_mm": 300, "position_max_mm": 276}})[0]


def test_the_virtual_boards_stroke_is_the_rigs() -> None:
    """A sim link's stroke is its plant's: a shorter one moves the upper margin."""
    data = {
        "link": {
            "kind": "sim",
            "board": {"plant": {"name": "table1", "stroke_mm": 150}, "y0_mm": 75.0},
        },
        "reference": {"kind": "square", "amplitude_mm": 5.0},
        "safety": {"position_max_mm": 125.0},
    }
    assert parse_config(data).stroke_mm == 150.0
    assert checks(data)[0] == []
    data["safety"] = {"position_max_mm": 130.0}
    assert any(
        "safety.position_max_mm: 130.0 — 20 mm from the end stop at 150 mm" in e
        for e in checks(data)[0]
    )


def test_a_reference_wider_than_the_soft_limits_is_refused() -> None:
    """Issue 16.5: a 5000 mm square wave with soft limits 25-175 mm cannot be followed from any
    start."""
    errors, _ = checks({"link": CAN, "reference": {"kind": "square", "amplitude_mm": 5000}})
    assert errors == [
        "reference: [0, 5000] — r from 0 to 5000 mm spans 5000 mm, more than "
        "the 150 mm between the soft limits [25, 175] mm: no start position "
        "keeps it inside them"
    ]


@pytest.mark.parametrize(
    ("reference", "span"),
    [
        ({"kind": "sine", "amplitude_mm": 80.0}, "[-80, 80]"),
        ({"kind": "step", "initial_mm": -100.0, "final_mm": 60.0}, "[-100, 60]"),
        ({"kind": "ramp", "rate_mm_s": 1.0}, "[0, inf]"),
        ({"kind": "square", "amplitude_mm": -151.0}, "[-151, 0]"),
    ],
)
def test_every_reference_kind_knows_its_range(reference: dict[str, Any], span: str) -> None:
    errors, _ = checks({"link": CAN, "reference": reference})
    assert len(errors) == 1 and errors[0].startswith(f"reference: {span} — "), errors


def test_a_ramp_within_the_run_is_judged_over_its_duration() -> None:
    ok = {"link": CAN, "duration_s": 100.0, "reference": {"kind": "ramp", "rate_mm_s": 1.0}}
    assert checks(ok)[0] == []
    assert checks({**ok, "duration_s": 200.0})[0]
    assert (
        checks({"link": CAN, "reference": {"kind": "ramp", "rate_mm_s": 1.0, "end_mm": 100.0}})[0]
        == []
    )


def test_an_absolute_reference_must_lie_inside_the_soft_limits() -> None:
    inside = {"kind": "square", "offset_mm": 50.0, "amplitude_mm": 20.0, "relative_to_start": False}
    assert checks({"link": CAN, "reference": inside})[0] == []
    errors, _ = checks({"link": CAN, "reference": {**inside, "offset_mm": 10.0}})
    assert errors == [
        "reference: [10, 30] — r from 10 to 30 mm: outside the soft limits [25, 175] mm"
    ]


def test_a_relative_reference_from_a_known_start_is_checked_from_there() -> None:
    """The virtual board's y0_mm is where the rod starts: y0 + r must stay inside."""
    assert (
        checks(
            {
                "link": {"kind": "sim", "board": {"y0_mm": 155.0}},
                "reference": {"kind": "square", "amplitude_mm": 20.0},
            }
        )[0]
        == []
    )
    errors, _ = checks(
        {
            "link": {"kind": "sim", "board": {"y0_mm": 160.0}},
            "reference": {"kind": "square", "amplitude_mm": 20.0},
        }
    )
    assert errors == [
        "reference: [0, 20] — relative to the start at link.board.y0_mm = 160 mm "
        "it reaches 160 to 180 mm, outside the soft limits [25, 175] mm"
    ]
    errors, _ = checks(
        {"link": CAN, "sim": {"transport": {"kind": "serial", "port": "/x"}, "y0_mm": 10.0}}
    )
    assert errors == [
        "sim.y0_mm: 10.0 — the virtual board starts outside the soft limits [25, 175] mm"
    ]


def test_a_relative_reference_from_an_unknown_start_warns_with_the_start_positions() -> None:
    errors, warnings = checks({"link": CAN, "reference": {"kind": "square", "amplitude_mm": 20.0}})
    assert errors == []
    assert warnings == [
        "reference: relative to the start position, r from 0 to 20 mm: it "
        "stays inside the soft limits [25, 175] mm only if the rod starts "
        "between 25 and 155 mm; from a start below 25 mm or above 155 mm it "
        "leaves them (SOFT_LIMIT)"
    ]


def test_check_config_and_run_refuse_and_warn(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("link: {kind: can}\nreference:\n  kind: square\n  amplitude_mm: 5000\n")
    assert cli_main(["check-config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "reference: [0, 5000] — " in err and "(line 2)" in err
    with pytest.raises(ConfigError):
        load_checked(bad)
    assert cli_main(["run", "--config", str(bad)]) == 2
    assert "reference: [0, 5000]" in capsys.readouterr().err
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump({"link": CAN}))
    assert cli_main(["check-config", str(good)]) == 0
    captured = capsys.readouterr()
    assert "warning: reference: relative to the start position" in captured.err
    assert yaml.safe_load(captured.out)["link"]["kind"] == "can"

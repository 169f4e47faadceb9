"""`hydrod bench fig10`: the command runs the Fig. 10 scenario and emits the agreed JSON keys
(a short run here; the real figures come from running the bench itself)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hydrod.cli import main

KEYS = {
    "rms_mm",
    "rms_second_half_mm",
    "max_abs_mm",
    "steady_state_mm",
    "rms_motion_mm",
    "rms_rest_mm",
    "friction_estimates_volts",
    "friction_true_volts",
    "param_drift",
    "step_us",
    "rest_sigma_sign_changes",
    "rest_w_jumps",
}


def test_json_is_keyed_by_mass_and_mode_with_all_figures(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "fig10.png"
    code = main(
        [
            "bench",
            "fig10",
            "--duration",
            "20",
            "--long",
            "30",
            "--tune-duration",
            "4",
            "--mass",
            "15kg",
            "--json",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)  # only the document: progress goes to stderr
    done = [json.loads(line) for line in captured.err.splitlines() if '"progress_done"' in line]
    # off a tty, progress is a structlog record (issue 16.9): tuning + five modes
    assert [(d["done"], d["total"], d["unit"]) for d in done] == [(6.0, 6.0, "runs")]
    assert set(doc["15kg"]) == {"none", "static", "coulomb", "both", "pid"}
    for mode, figures in doc["15kg"].items():
        assert set(figures) >= KEYS, mode
    assert doc["15kg"]["both"]["long_run"]["duration_s"] == pytest.approx(30.0)
    assert doc["15kg"]["pid"]["pid_gains"]["kp_v_per_mm"] > 0.0
    assert out.stat().st_size > 10_000  # a real PNG was written
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_fixed_pid_gains_skip_tuning_and_bad_gains_are_refused(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert (
        main(
            [
                "bench",
                "fig10",
                "--duration",
                "10",
                "--mass",
                "1.5kg",
                "--no-plot",
                "--pid-gains",
                "1,0.5,0.1,0.2",
            ]
        )
        == 0
    )
    assert "given by --pid-gains" in capsys.readouterr().out
    assert (
        main(["bench", "fig10", "--duration", "10", "--no-plot", "--pid-gains", "1,-2,0,0.2"]) == 2
    )
    assert "pid.ki_v_per_mm_s" in capsys.readouterr().err


def test_headline_mrac_both_beats_the_tuned_pid_by_the_readme_ratio(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """README "How good is the control?": the paper's Fig. 10 run as the bench does it (120 s,
    40 % off, the PID tuned per mass). 15 kg: MRAC-both's second-half RMS is 0.086x the tuned PID's
    (0.0209 vs 0.242 mm; the bench is deterministic, the band is rounding of the README's
    figure) and the best of all modes. 1.5 kg: MRAC-both 0.0021 vs the PID's 0.0231 mm
    (0.092x); the other MRAC modes beat the PID there too, but by 1.06-1.44x only."""
    assert main(["bench", "fig10", "--json", "--no-plot"]) == 0
    doc = json.loads(capsys.readouterr().out)
    rms2 = {
        mass: {mode: doc[mass][mode]["rms_second_half_mm"] for mode in doc[mass]}
        for mass in ("15kg", "1.5kg")
    }
    heavy, light = rms2["15kg"], rms2["1.5kg"]
    assert heavy["both"] / heavy["pid"] == pytest.approx(0.086, abs=0.0006)
    assert heavy["both"] / heavy["none"] == pytest.approx(0.095, abs=0.0006)
    assert heavy["both"] == pytest.approx(0.0209, abs=0.0001)
    assert min(heavy, key=heavy.__getitem__) == "both"
    assert doc["meta"]["targets_15kg"]["both_vs_pid_rms_second_half"]["met"] is True
    assert light["both"] / light["pid"] == pytest.approx(0.092, abs=0.002)
    assert min(light, key=light.__getitem__) == "both"
    for mode in ("none", "static", "coulomb"):
        assert 0.6 <= light[mode] / light["pid"] < 1.0, mode
    # the tuner finds the gains the PID specification uses (test_control_pid.TUNED_15KG)
    gains = doc["15kg"]["pid"]["pid_gains"]
    assert gains["kp_v_per_mm"] == pytest.approx(6.4787, rel=1e-3)
    assert gains["ki_v_per_mm_s"] == pytest.approx(57.484, rel=1e-3)

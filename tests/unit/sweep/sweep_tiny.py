"""A tiny matrix for the sweep specs: the table1 plant (fast), short runs, a tuned PID with a
small budget, the MRAC from `hydrod identify`, and one variant whose runs fault."""

from __future__ import annotations

from typing import Any

TINY: dict[str, Any] = {
    "version": 1,
    "name": "tiny",
    "duration_s": 20.0,
    "base": {
        "period_s": 0.1,
        "link": {"kind": "sim", "board": {"y0_mm": 100.0, "plant": {"name": "table1"}}},
        "controller": {"nominal": {"a1": 1.9685, "a2": -0.9685, "b0": 0.2174, "b1": 0.0049}},
    },
    "axes": {
        "load": {"15kg": {"link": {"board": {"plant": {"mass": "15kg"}}}}},
        "plant": {
            "nominal": {},
            "coulomb_x2": {
                "link": {"board": {"plant": {"f_c_pos_volts": 1.0, "f_c_neg_volts": 0.6}}}
            },
        },
        "reference": {
            "square": {"reference": {"kind": "square", "amplitude_mm": 5.0, "period_s": 10.0}},
            "trapezoid": {
                "reference": {
                    "kind": "trapezoid",
                    "amplitude_mm": 5.0,
                    "ramp_s": 1.0,
                    "hold_s": 4.0,
                }
            },
            # 150 mm up from 100 mm: beyond the stroke, every run faults
            "too_far": {
                "reference": {"kind": "step", "initial_mm": 0.0, "final_mm": 150.0, "at_s": 1.0}
            },
        },
    },
    "nominal": {"15kg": "15kg/nominal/square"},
    "controllers": {
        "pid": {
            "baseline": True,
            "controller": {"mode": "pid"},
            "tune": {
                "parameters": ["kp_v_per_mm", "ki_v_per_mm_s"],
                "starts": [{"kp_v_per_mm": 2.0, "ki_v_per_mm_s": 5.0}],
                "max_evaluations": 12,
                "duration_s": 10.0,
            },
        },
        "mrac_both": {"controller": {"mode": "both"}, "nominal_from_identify": True},
    },
}

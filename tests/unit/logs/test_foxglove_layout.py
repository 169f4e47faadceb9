"""configs/foxglove/hydrod.json, the Foxglove / Lichtblick layout: every plotted path is a field
the daemon logs (an MRAC run of a shipped config), the Log panel shows /hydrod/log, and the
layout tree and the panel configs name the same panels."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from hydrod.config import load_config
from hydrod.cycle import sample_layout
from hydrod.daemon import build_control
from hydrod.logs import LOG_TOPIC, SAMPLE_TOPIC

REPO = Path(__file__).resolve().parents[3]
LAYOUT = REPO / "configs" / "foxglove" / "hydrod.json"


def _leaves(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def test_the_layout_plots_logged_fields_and_shows_the_log_panel() -> None:
    doc = json.loads(LAYOUT.read_text(encoding="utf-8"))
    panels = doc["configById"]
    assert sorted(_leaves(doc["layout"])) == sorted(panels)
    fields = set(
        sample_layout(
            build_control(load_config(REPO / "configs" / "sim-table1-15kg.yaml")).controller
        ).names
    )
    plotted = set()
    for pid, cfg in panels.items():
        if pid.startswith("Plot!"):
            assert cfg["xAxisVal"] == "timestamp" and cfg["paths"], pid
            for path in cfg["paths"]:
                topic, field = path["value"].rsplit(".", 1)
                assert topic == SAMPLE_TOPIC and field in fields, path
                plotted.add(field)
    # The paper's views: x, r and y; e; w and its parts; the friction estimates; pressures.
    assert {
        "r_mm",
        "x_mm",
        "y_mm",
        "e_mm",
        "w_volts",
        "u_volts",
        "sigma_volts",
        "f_s_pos_volts",
        "f_s_neg_volts",
        "f_c_pos_volts",
        "f_c_neg_volts",
        "p_a_bar",
        "p_b_bar",
    } <= plotted
    logs = [cfg for pid, cfg in panels.items() if pid.startswith("RosOut!")]  # the Log panel
    assert len(logs) == 1 and logs[0]["topicToRender"] == LOG_TOPIC

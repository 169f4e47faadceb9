"""The paper's Fig. 10 on the table1 plant (same as `hydrod bench fig10`); see
hydrod/paper/fig10.py for the scenario, the PID tuning and how step_us is measured."""

from __future__ import annotations

import sys

from hydrod.paper.fig10 import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

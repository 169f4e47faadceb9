"""Where a helper thread runs relative to the control loop (one decision, for every helper).

A thread started by the loop's thread inherits its real-time priority and its CPU. The MCAP
writer, the operator socket, the watchdog cover, a log close and a reload all take the GIL:

* at the loop's own SCHED_FIFO priority the loop, woken by its deadline or its SAMPLE, would
  wait until the helper blocks (the writer's chunk: ~0.4 ms at 10 Hz, ~10 ms at 1 kHz);
* at an ordinary priority any process could preempt the helper while it holds the GIL, and
  the loop would wait for it (measured with the operator socket's thread polled at 20 Hz:
  lateness p99 0.1 -> 17 us, max 1.6 ms; bench/loop_timing.py --service);
* one priority below, the loop still preempts it and gets the GIL within the switch
  interval, and it still runs before every ordinary process (the flush interval holds).
"""

from __future__ import annotations

import contextlib
import os


def below_the_loop() -> None:
    """Run the calling thread one SCHED_FIFO/RR priority below the thread that created it
    (SCHED_OTHER under priority 2; unchanged when that is not real-time). Lowering needs no
    privilege; any refusal leaves the priority as it was."""
    with contextlib.suppress(OSError, AttributeError):
        policy = os.sched_getscheduler(0)  # 0: the calling thread
        if policy in (os.SCHED_FIFO, os.SCHED_RR):
            prio = os.sched_getparam(0).sched_priority
            if prio > 1:
                os.sched_setscheduler(0, policy, os.sched_param(prio - 1))
            else:
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))

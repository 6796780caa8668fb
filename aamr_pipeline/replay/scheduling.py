"""The loop's scheduling while it plays: a real-time priority (loop_priority) and the
objects made before it out of the garbage collector's way (setup_frozen)."""

from __future__ import annotations

import gc
from contextlib import contextmanager

LOOP_PRIORITY = 10  # SCHED_FIFO priority of the loop in real time (1-99)


@contextmanager
def loop_priority(real_time: bool):
    """The loop's thread at a real-time priority (SCHED_FIFO) while it plays in real
    time, where the system allows it (root or CAP_SYS_NICE; else it keeps its own),
    as a robot's control loop runs. Yields the policy in use ("fifo" or "normal").

    On one core the ground model's process (SCHED_IDLE) still took a whole scheduler
    tick from the loop now and then: in one replay in three, 4 ms were added to a third
    of the controller steps (the step's thread time 1 ms, its wall time 5 ms), while
    an update ran. Under SCHED_FIFO the loop runs whenever it is ready. The kernel
    keeps 5 % of each second for other tasks (sched_rt_runtime_us); processes started
    meanwhile do not inherit the priority (SCHED_RESET_ON_FORK). At --rate max the loop
    keeps its own: there it waits for the ground model, it has no deadline."""
    import os

    before = os.sched_getscheduler(0), os.sched_getparam(0)
    policy = "normal"
    if real_time and hasattr(os, "SCHED_FIFO"):
        try:
            flags = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
            os.sched_setscheduler(0, flags, os.sched_param(LOOP_PRIORITY))
            policy = "fifo"
        except OSError:
            pass
    try:
        yield policy
    finally:
        if policy == "fifo":
            os.sched_setscheduler(0, before[0], before[1])


@contextmanager
def setup_frozen():
    """The objects made before the loop (the log's arrays, the configuration, the
    modules) moved out of the garbage collector's generations while it runs: a full
    collection among them took 47-70 ms, two or three deadlines, and one could fall in
    any cycle; after gc.freeze a collection scans only what the loop has made since."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()

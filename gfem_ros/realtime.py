"""Scheduling priority for a 1 kHz loop (the haptic renderer, a device).

A loop that must answer every millisecond loses to the simulation and to anything else on a
busy machine under Linux's fair scheduler: its wake-ups wait for others' time slices (measured
on the 2-core dev machine: a p99 pose-to-wrench latency of tens of ms at normal priority).
The usual answer for haptic and control loops is real-time scheduling: SCHED_FIFO preempts every
normal task at once. Measured here it backfires: with the renderer and the device at SCHED_FIFO
(all their threads, the middleware's included) the node's simulation and executor threads
stalled for seconds at a time on the loaded 2-core machine (priority inversion, presumably
through the middleware's shared-memory transport), so it is not the default. It needs CAP_SYS_NICE or an rtprio limit (`ulimit -r`, /etc/security/
limits.conf); without it a lower nice value is tried (also privileged beyond the soft limit),
and else the loop runs at normal priority, saying so. The loop sleeps between ticks, so it never
holds a core (and Linux keeps 5 % of each second for normal tasks anyway).
"""

from __future__ import annotations

import os

__all__ = ["PRIORITIES", "raise_priority"]

FIFO_PRIORITY = 10  # above normal tasks, below kernel threads and IRQ handlers (50)
NICE = -10


def _threads() -> list[int]:
    """This process's thread ids (the middleware's receive threads wake the loop too)."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


PRIORITIES = ("normal", "nice", "fifo")


def raise_priority(priority: str = "normal") -> str:
    """Ask for `priority` (PRIORITIES: normal; nice: -10; fifo: SCHED_FIFO, else nice -10) for
    every thread of this process (threads started later inherit it from theirs); what it got,
    in words."""
    if priority not in PRIORITIES:
        raise ValueError(f"priority is {priority!r}; allowed: {', '.join(PRIORITIES)}")
    if priority == "normal":
        return "normal (not asked)"
    if priority == "fifo":
        try:
            for tid in _threads():
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
            return f"SCHED_FIFO {FIFO_PRIORITY}"
        except (PermissionError, OSError, AttributeError):
            pass  # try nice instead
    try:
        for tid in _threads():
            os.setpriority(os.PRIO_PROCESS, tid, NICE)
        return f"nice {NICE}"
    except (PermissionError, OSError, AttributeError) as e:
        return f"normal (no permission to raise the priority: {e.__class__.__name__})"

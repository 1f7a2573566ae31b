"""A fixed-rate loop against the monotonic clock that counts its deadline misses."""

from __future__ import annotations

import threading
import time


class FixedRate:
    """Ticks at `hz`. A tick that starts after its time is a deadline miss.

    `catch_up` = 0: the schedule then restarts from now instead of firing a burst of late ticks
    (a late haptic tick is worth less than a fresh one). `catch_up` = N > 0: while the loop is at
    most N periods behind, the late ticks fire at once and the schedule holds, so a loop whose
    ticks fit their period on average runs as many ticks as periods have passed (the simulation:
    simulated time stays wall time across a slow step). Further behind, it restarts from now.
    """

    def __init__(self, hz: float, catch_up: int = 0):
        self.period = 1.0 / float(hz)
        self.catch_up = int(catch_up)
        self.next = time.monotonic() + self.period
        self.ticks = 0
        self.misses = 0

    def set_rate(self, hz: float) -> None:
        self.period = 1.0 / float(hz)

    def restart(self, at: float) -> None:
        """The schedule restarts at monotonic time `at` (a tick that fired then): nothing late
        before it is caught up after it."""
        self.next = at + self.period

    def wait(self, stop: threading.Event) -> bool:
        """Sleep until the next tick; False once `stop` is set."""
        now = time.monotonic()
        remaining = self.next - now
        if remaining < 0.0:
            self.misses += 1
            if -remaining <= self.catch_up * self.period:
                self.next += self.period  # this late tick now; the schedule holds
            else:
                self.next = now + self.period
        else:
            if stop.wait(remaining):
                return False
            self.next += self.period
        self.ticks += 1
        return not stop.is_set()

"""A fixed-rate loop against the monotonic clock that counts its deadline misses."""

from __future__ import annotations

import threading
import time


class FixedRate:
    """Ticks at `hz`. A tick whose work overran its period is a deadline miss; the schedule then
    restarts from now instead of firing a burst of late ticks (a late haptic or simulation tick
    is worth less than a fresh one)."""

    def __init__(self, hz: float):
        self.period = 1.0 / float(hz)
        self.next = time.monotonic() + self.period
        self.ticks = 0
        self.misses = 0

    def set_rate(self, hz: float) -> None:
        self.period = 1.0 / float(hz)

    def wait(self, stop: threading.Event) -> bool:
        """Sleep until the next tick; False once `stop` is set."""
        remaining = self.next - time.monotonic()
        if remaining < 0.0:
            self.misses += 1
            self.next = time.monotonic() + self.period
        else:
            if stop.wait(remaining):
                return False
            self.next += self.period
        self.ticks += 1
        return not stop.is_set()

"""gfem_ros.rate.FixedRate: the schedule after a late tick, with and without catching up.

The assertions compare the schedule with clock readings taken before the calls, so a loaded
machine can only make a stall longer; catching up has 1.5 periods (150 ms) of slack."""

import threading
import time

from gfem_ros.rate import FixedRate

PERIOD = 0.1


def _stalled(catch_up: int, stall_periods: float):
    rate = FixedRate(1.0 / PERIOD, catch_up=catch_up)
    stop = threading.Event()
    assert rate.wait(stop)  # on time
    start = rate.next - PERIOD  # the tick that just fired
    time.sleep(stall_periods * PERIOD)  # a slow step
    return rate, stop, start


def test_without_catch_up_a_late_tick_restarts_the_schedule():
    rate, stop, start = _stalled(catch_up=0, stall_periods=3.5)
    before = time.monotonic()
    assert rate.wait(stop)  # late: fires at once
    assert rate.misses == 1
    assert rate.next >= before + PERIOD  # the next tick a period from now: the stalled periods are lost


def test_catching_up_holds_the_schedule_within_its_limit():
    rate, stop, start = _stalled(catch_up=5, stall_periods=3.5)
    late = 0
    while rate.next < time.monotonic():  # the ticks the stall made late fire back to back
        assert rate.wait(stop)
        late += 1
    assert late >= 3 and rate.misses == late
    assert abs(rate.next - (start + (1 + late) * PERIOD)) < 1e-9  # still on the first schedule


def test_catching_up_gives_up_past_its_limit():
    rate, stop, start = _stalled(catch_up=2, stall_periods=6.0)
    before = time.monotonic()
    assert rate.wait(stop)
    assert rate.misses == 1
    assert rate.next >= before + PERIOD  # restarted from now, not start + 2 periods


def test_a_restart_forgets_the_lateness_before_it():
    rate, stop, start = _stalled(catch_up=5, stall_periods=3.5)
    now = time.monotonic()
    rate.restart(now)
    assert rate.next == now + PERIOD

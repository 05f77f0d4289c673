"""Clocks: simulated (lock-step, as fast as the machine allows) and real-time (monotonic, sleeping).

Only the scheduler uses a clock; components get the time through their context.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """What the scheduler needs: the current time and a way to wait for a tick's start."""

    realtime: bool

    def now_ns(self) -> int: ...

    def wait_until(self, t_ns: int) -> None: ...


class SimClock:
    """Simulated time: `wait_until` jumps there at once, so runs are as fast as possible and exact."""

    realtime = False

    def __init__(self, start_ns: int = 0) -> None:
        self._now = start_ns

    def now_ns(self) -> int:
        return self._now

    def wait_until(self, t_ns: int) -> None:
        if t_ns > self._now:
            self._now = t_ns

    def advance(self, dt_ns: int) -> None:
        self._now += dt_ns


class RealTimeClock:
    """Monotonic wall time since construction; `wait_until` sleeps until that moment."""

    realtime = True

    def __init__(self) -> None:
        self._origin = time.monotonic_ns()

    def now_ns(self) -> int:
        return time.monotonic_ns() - self._origin

    def wait_until(self, t_ns: int) -> None:
        delay = t_ns - self.now_ns()
        if delay > 0:
            time.sleep(delay / 1e9)

"""Event throttling: a repeating event is reported a few times, then suppressed and summarised.

As F Prime's event throttles: each (source, event id) may fire `limit` times in a `window_ns` of time;
further ones are counted, and the next one after the window says how many were suppressed.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class _Budget:
    window_start_ns: int
    count: int = 0
    suppressed: int = 0


@dataclass
class EventThrottle:
    """Decides whether an event is reported; remembers how many it suppressed per key."""

    limit: int = 5
    window_ns: int = 10_000_000_000
    _budgets: dict[tuple[str, str], _Budget] = field(default_factory=dict)

    def admit(self, source: str, event_id: str, now_ns: int) -> tuple[bool, int]:
        """(report it?, number suppressed since the last reported one)."""
        key = (source, event_id)
        budget = self._budgets.get(key)
        if budget is None or now_ns - budget.window_start_ns >= self.window_ns:
            suppressed = budget.suppressed if budget else 0
            self._budgets[key] = _Budget(window_start_ns=now_ns, count=1)
            return True, suppressed
        if budget.count < self.limit:
            budget.count += 1
            return True, 0
        budget.suppressed += 1
        return False, 0

    def total_suppressed(self) -> int:
        return sum(b.suppressed for b in self._budgets.values())

"""The bus interface: publish, subscribe with a queue depth and an overflow policy, tap, close.

Backends register by name and are imported lazily (as python-can finds its interfaces), so zenoh and
CAN plug in without touching components. Messages are opaque objects here; the backend that crosses a
process boundary encodes them with `fsw.messages`.
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from typing import Any

KEEP_LATEST = "keep_latest"
KEEP_ALL = "keep_all"

Tap = Callable[[str, Any], None]


class BusClosed(RuntimeError):
    """Raised when publishing on or subscribing to a closed bus."""


class Subscription:
    """A subscriber's queue on one topic. Backends `push`; the owner `drain`s or `pop_latest`s.

    keep_latest: a ring of `depth`, the oldest is dropped when full. keep_all: up to `depth` are kept and
    newer ones are refused when full. Either way every dropped message is counted in `dropped`.
    """

    def __init__(self, topic: str, depth: int, policy: str, name: str = "") -> None:
        if depth < 1:
            raise ValueError(f"subscription to {topic}: depth must be >= 1, got {depth}")
        if policy not in (KEEP_LATEST, KEEP_ALL):
            raise ValueError(f"subscription to {topic}: unknown overflow policy {policy!r}")
        self.topic = topic
        self.depth = depth
        self.policy = policy
        self.name = name
        self.received = 0
        self.dropped = 0
        self.closed = False
        self._queue: deque[Any] = deque()
        self._lock = threading.Lock()

    def push(self, msg: Any) -> None:
        with self._lock:
            self.received += 1
            if len(self._queue) >= self.depth:
                self.dropped += 1
                if self.policy == KEEP_ALL:
                    return
                self._queue.popleft()
            self._queue.append(msg)

    def drain(self) -> list[Any]:
        """Every queued message, oldest first, and empty the queue."""
        with self._lock:
            items = list(self._queue)
            self._queue.clear()
        return items

    def pop_latest(self) -> Any | None:
        """The newest queued message (None if none), and empty the queue."""
        with self._lock:
            if not self._queue:
                return None
            latest = self._queue[-1]
            self._queue.clear()
        return latest

    def __len__(self) -> int:
        return len(self._queue)


class Bus(ABC):
    """A message bus. `publish` delivers to every subscription of the topic and to every tap."""

    def __init__(self) -> None:
        self.published: dict[str, int] = {}
        self.subscriptions: list[Subscription] = []
        self.closed = False

    @abstractmethod
    def publish(self, topic: str, msg: Any) -> None:
        """Send `msg` on `topic`."""

    @abstractmethod
    def subscribe(self, topic: str, *, depth: int = 10, policy: str = KEEP_LATEST,
                  name: str = "") -> Subscription:
        """A new queue receiving every message published on `topic` from now on."""

    @abstractmethod
    def tap(self, callback: Tap) -> None:
        """Call `callback(topic, msg)` for every message on the bus (recorders, bridges)."""

    def unsubscribe(self, sub: Subscription) -> None:
        sub.closed = True
        if sub in self.subscriptions:
            self.subscriptions.remove(sub)

    def close(self) -> None:
        self.closed = True

    def dropped_by_subscriber(self) -> dict[str, int]:
        """Messages dropped by each subscriber's overflow policy, as `name@topic -> count`."""
        return {f"{s.name or '?'}@{s.topic}": s.dropped for s in self.subscriptions if s.dropped}

    def total_published(self) -> int:
        return sum(self.published.values())

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

"""The default backend: in-process, synchronous, deterministic and zero-copy.

`publish` hands the very same message object to each subscription queue in subscription order, then
to each tap, before returning; so a run's delivery order depends only on the publish order.
"""

from __future__ import annotations

from typing import Any

from bus.base import KEEP_LATEST, Bus, BusClosed, Subscription, Tap


class InProcessBus(Bus):
    """Topic -> subscriptions map in one process."""

    def __init__(self, **config: Any) -> None:
        super().__init__()
        if config:
            raise ValueError(f"in-process bus takes no options, got {sorted(config)}")
        self._by_topic: dict[str, list[Subscription]] = {}
        self._taps: list[Tap] = []

    def publish(self, topic: str, msg: Any) -> None:
        if self.closed:
            raise BusClosed(f"publish on {topic}: bus is closed")
        self.published[topic] = self.published.get(topic, 0) + 1
        for sub in self._by_topic.get(topic, ()):
            sub.push(msg)
        for tap in self._taps:
            tap(topic, msg)

    def subscribe(self, topic: str, *, depth: int = 10, policy: str = KEEP_LATEST,
                  name: str = "") -> Subscription:
        if self.closed:
            raise BusClosed(f"subscribe to {topic}: bus is closed")
        sub = Subscription(topic, depth, policy, name)
        self._by_topic.setdefault(topic, []).append(sub)
        self.subscriptions.append(sub)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        subs = self._by_topic.get(sub.topic, [])
        if sub in subs:
            subs.remove(sub)
        super().unsubscribe(sub)

    def tap(self, callback: Tap) -> None:
        self._taps.append(callback)

"""In-process bus: delivery order, zero copy, queue policies and drop counting, taps, registry."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bus import KEEP_ALL, KEEP_LATEST, BusClosed, UnknownBackend, create_bus
from bus.base import Subscription


def test_publish_delivers_same_object_to_every_subscriber_in_order():
    bus = create_bus("inprocess")
    a = bus.subscribe("/t", depth=5, name="a")
    b = bus.subscribe("/t", depth=5, name="b")
    payload = [object() for _ in range(3)]
    for p in payload:
        bus.publish("/t", p)
    assert a.drain() == payload and all(x is y for x, y in zip(b.drain(), payload, strict=True))
    assert bus.published == {"/t": 3}


@given(depth=st.integers(1, 10), n=st.integers(0, 30))
def test_keep_latest_keeps_newest_and_counts_drops(depth, n):
    sub = Subscription("/t", depth, KEEP_LATEST, "s")
    for i in range(n):
        sub.push(i)
    kept = sub.drain()
    assert kept == list(range(max(0, n - depth), n))
    assert sub.dropped == max(0, n - depth) and sub.received == n


@given(depth=st.integers(1, 10), n=st.integers(0, 30))
def test_keep_all_refuses_newest_when_full_and_counts_drops(depth, n):
    sub = Subscription("/t", depth, KEEP_ALL, "s")
    for i in range(n):
        sub.push(i)
    assert sub.drain() == list(range(min(n, depth)))
    assert sub.dropped == max(0, n - depth)


def test_drops_are_reported_per_subscriber():
    bus = create_bus()
    bus.subscribe("/t", depth=1, name="slow")
    bus.subscribe("/t", depth=10, name="fast")
    for i in range(4):
        bus.publish("/t", i)
    assert bus.dropped_by_subscriber() == {"slow@/t": 3}


def test_tap_sees_every_topic_and_closed_bus_refuses():
    bus = create_bus()
    seen = []
    bus.tap(lambda topic, msg: seen.append((topic, msg)))
    bus.publish("/a", 1)
    bus.publish("/b", 2)
    assert seen == [("/a", 1), ("/b", 2)]
    bus.close()
    with pytest.raises(BusClosed, match="/a"):
        bus.publish("/a", 3)


def test_unknown_backend_and_bad_queue_are_named():
    with pytest.raises(UnknownBackend, match="nosuch"):
        create_bus("nosuch")
    with pytest.raises(ValueError, match="depth"):
        Subscription("/t", 0, KEEP_LATEST)
    with pytest.raises(ValueError, match="policy"):
        Subscription("/t", 1, "keep_some")

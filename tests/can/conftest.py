"""Fixtures for the CAN tests: a fresh python-can virtual channel per test and a raw peer on it."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import can
import pytest

_ids = itertools.count()


@pytest.fixture
def channel() -> str:
    """A virtual channel name no other test uses (virtual buses on one channel see each other)."""
    return f"test-can-{next(_ids)}"


@pytest.fixture
def peer(channel: str) -> Iterator[can.BusABC]:
    """A raw python-can bus on the test's channel, standing in for the other node."""
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()

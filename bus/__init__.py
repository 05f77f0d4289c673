"""Bus backends, found by name and imported only when used."""

from __future__ import annotations

import importlib
from typing import Any

from bus.base import KEEP_ALL, KEEP_LATEST, Bus, BusClosed, Subscription

BACKENDS: dict[str, str] = {
    "inprocess": "bus.inprocess:InProcessBus",
    "zenoh": "bus.zenoh_bus:ZenohBus",
}


class UnknownBackend(ValueError):
    """The deployment named a bus backend that is not registered."""


def create_bus(kind: str = "inprocess", **config: Any) -> Bus:
    """Instantiate the backend registered as `kind` with its options."""
    target = BACKENDS.get(kind)
    if target is None:
        raise UnknownBackend(f"unknown bus backend {kind!r} (known: {', '.join(sorted(BACKENDS))})")
    module_name, attr = target.split(":")
    cls = getattr(importlib.import_module(module_name), attr)
    bus: Bus = cls(**config)
    return bus


__all__ = ["BACKENDS", "KEEP_ALL", "KEEP_LATEST", "Bus", "BusClosed", "Subscription", "UnknownBackend",
           "create_bus"]

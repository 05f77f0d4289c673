"""When did a breach happen? Recorded telemetry replayed through one actionpoint of a table, offline.

FDIR's detection latency has two parts: the fault has to show in the telemetry (physics, the monitors'
filters, the watchpoints' persistence), and FDIR has to act on the sample that completes the breach
(transport and scheduling: the "same control cycle" target). `breach_time` finds the moment the
actionpoint's trip expression first held on the samples as stamped, so the campaign can measure the
second part; with `raw=True` every persistence is 1 and nothing goes stale: the first breaching sample.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from typing import Any

from fdir.actionpoints import ApState
from fdir.config import FdirTable
from fdir.engine import FdirEngine
from fdir.expressions import Truth, names

Frame = tuple[float, str, Mapping[str, Any]]
"""(stamp s, component instance, telemetry values) as in a TelemetryFrame."""


def single_actionpoint_table(table: FdirTable, actionpoint: str, *, raw: bool = False) -> FdirTable:
    """`table` reduced to one actionpoint (active, no hold) and the watchpoints of its trip expression;
    `raw`: persistence 1 and no staleness. ValueError for an unknown actionpoint."""
    spec = next((a for a in table.actionpoints if a.name == actionpoint), None)
    if spec is None:
        known = ", ".join(a.name for a in table.actionpoints)
        raise ValueError(f"breach: no actionpoint {actionpoint!r} in table {table.name!r} (known: {known})")
    used = names(spec.trip_expr)
    watchpoints = tuple(
        dataclasses.replace(w, persistence=1, stale_after_s=None) if raw else w
        for w in table.watchpoints if w.name in used)
    only = dataclasses.replace(spec, state=ApState.ACTIVE, hold_s=0.0, clear="ground")
    return dataclasses.replace(table, watchpoints=watchpoints, actionpoints=(only,), health=None,
                               unchecked_channels=(), unused_watchpoints=())


def channels_of(table: FdirTable, actionpoint: str) -> set[str]:
    """The telemetry channels the actionpoint's trip expression reads (empty for an unknown one)."""
    spec = next((a for a in table.actionpoints if a.name == actionpoint), None)
    used = names(spec.trip_expr) if spec is not None else frozenset()
    return {w.channel for w in table.watchpoints if w.name in used}


def breach_time(table: FdirTable, actionpoint: str, frames: Iterable[Frame], *, after_s: float,
                raw: bool = False) -> float | None:
    """Stamp of the first frame at or after `after_s` at which the actionpoint's trip expression is TRUE
    (frames in stamp order); None if it never is."""
    engine = FdirEngine(single_actionpoint_table(table, actionpoint, raw=raw), start_s=after_s)
    state = engine.actionpoints[actionpoint]
    for t, component, values in frames:
        engine.take_frame(component, values, t)
        engine.evaluate(t)
        if t >= after_s - 1e-9 and state.stats.last_result is Truth.TRUE:
            return t
    return None

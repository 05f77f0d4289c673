"""The mission epoch: where a recording's times start (simulated runs at a fixed date so that records of
the same run are identical, real-time runs at their wall-clock start), and the deployment setting that
names another."""

from __future__ import annotations

import calendar
import datetime

MISSION_EPOCH_NS = 1_893_456_000 * 1_000_000_000
"""Mission epoch of simulated runs: 2030-01-01T00:00:00Z in nanoseconds since the Unix epoch."""


def mission_epoch_ns(realtime: bool, wall_start_ns: int | None = None) -> int:
    """The epoch a run's recorded times start at: `MISSION_EPOCH_NS` for a simulated run (deterministic,
    so records of the same run are identical), the wall-clock start (`time.time_ns()` taken by the caller
    when the run starts) for a real-time run, so the recording says when it happened."""
    if not realtime:
        return MISSION_EPOCH_NS
    if wall_start_ns is None or wall_start_ns < 0:
        raise ValueError(f"a real-time run's epoch is its wall-clock start in ns >= 0, got {wall_start_ns!r}")
    return wall_start_ns


def epoch_from_setting(setting: str, *, realtime: bool, wall_start_ns: int) -> int:
    """The epoch a deployment's `recorder.epoch` names: "" the default rule (`mission_epoch_ns`), "wall"
    the wall-clock start, or an ISO 8601 UTC time such as "2031-06-01T12:00:00Z" (ValueError otherwise)."""
    if setting == "":
        return mission_epoch_ns(realtime, wall_start_ns)
    if setting == "wall":
        return mission_epoch_ns(True, wall_start_ns)
    try:
        when = datetime.datetime.fromisoformat(setting)
    except ValueError:
        raise ValueError(f"expected \"\", \"wall\" or an ISO 8601 UTC time like 2030-01-01T00:00:00Z, "
                         f"got {setting!r}") from None
    if when.tzinfo is None or when.utcoffset() != datetime.timedelta(0):
        raise ValueError(f"the epoch must be in UTC (end it with Z), got {setting!r}")
    epoch = calendar.timegm(when.utctimetuple()) * 1_000_000_000 + when.microsecond * 1000
    if epoch < 0:
        raise ValueError(f"the epoch must not be before 1970, got {setting!r}")
    return epoch

"""Mission-level messages on topics whose names are contracts (DESIGN.md): modes, faults, stops."""

from __future__ import annotations

from typing import Any

from fsw.messages import Message
from fsw.msgs.foxglove import Time


class ModeChange(Message, frozen=True, kw_only=True):
    """Published on `/fsw/mode` at start and at every change, with its cause."""

    timestamp: Time = Time()
    mode: str
    previous: str = ""
    cause: str = ""
    navigation: str = "stereo"


class FaultStatus(Message, frozen=True, kw_only=True):
    """Published on `/sim/faults` when an injected fault starts and when it ends."""

    timestamp: Time = Time()
    fault_id: str
    kind: str
    target: str = ""
    active: bool
    start_s: float
    end_s: float | None = None
    params: dict[str, Any] = {}


class FaultDetection(Message, frozen=True, kw_only=True):
    """Published on `/fdir/detections` by FDIR when a monitor trips: what, which response, why."""

    timestamp: Time = Time()
    monitor: str
    fault_kind: str
    response: str
    cause: str = ""
    active: bool = True


class StopCommanded(Message, frozen=True, kw_only=True):
    """Published on `/fsw/stops` whenever the flight software stops the rover, with the reason (for
    people) and its `kind` (for tools): FDIR's fault kind (`obstacle_in_path`, `excessive_tilt`, ...) or
    guidance's stopping status (`hazard_stop`, `goal_reached`, ...)."""

    timestamp: Time = Time()
    reason: str
    source: str = ""
    kind: str = ""


class MissionStatus(Message, frozen=True, kw_only=True):
    """Published by the simulator on `/sim/mission`: the world's view of how the mission is going."""

    timestamp: Time = Time()
    distance_m: float = 0.0
    goal_reached: bool = False
    goal_distance_m: float = float("inf")
    collisions: int = 0
    collision_log: list[dict[str, Any]] = []
    finished: bool = False
    outcome: str = ""
    true_slip: float = 0.0

"""The long range traverse's stop-and-go cadence (the seed paper: stop, observe, plan, proceed).

The rover drives a step of ``step_length_m`` (path length of the estimated pose) or of ``step_turn_deg``
of heading change (a point turn drives no distance), whichever comes first, stops, stays still for
``observe_s`` so that the cameras settle and the frames of the observation are taken at rest, then
drives the next step. The turn bound is MER's VO rule (an update at least every 18 deg of heading): the
frames of one step must still see the same ground. ``step_length_m = 0`` turns the cadence off: the
rover drives continuously.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class StopAndGo:
    """Where the rover is in the cadence: distance driven in this step, and when the observation ends."""

    step_length_m: float
    observe_s: float
    step_turn_deg: float = 15.0
    driven_m: float = 0.0
    turned_rad: float = 0.0
    last_xy: tuple[float, float] | None = None
    last_yaw: float | None = None
    observe_until_s: float = -math.inf
    steps_done: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.step_length_m) and self.step_length_m >= 0.0):
            raise ValueError(f"step_length_m: must be finite and >= 0, got {self.step_length_m}")
        if not (math.isfinite(self.observe_s) and self.observe_s >= 0.0):
            raise ValueError(f"observe_s: must be finite and >= 0, got {self.observe_s}")
        if not (math.isfinite(self.step_turn_deg) and self.step_turn_deg > 0.0):
            raise ValueError(f"step_turn_deg: must be finite and > 0, got {self.step_turn_deg}")

    @property
    def enabled(self) -> bool:
        return self.step_length_m > 0.0

    def hold(self, t_s: float, x: float, y: float, yaw: float = 0.0) -> bool:
        """Must the rover stand still now (observing)? Call at every control step it would drive, with the
        pose: path length and heading change accumulate from it; a new step starts where the observation
        ended."""
        if not self.enabled:
            return False
        if self.last_xy is not None:
            self.driven_m += math.hypot(x - self.last_xy[0], y - self.last_xy[1])
        if self.last_yaw is not None:
            self.turned_rad += abs(math.remainder(yaw - self.last_yaw, math.tau))
        self.last_xy, self.last_yaw = (x, y), yaw
        if t_s < self.observe_until_s:
            return True
        if self.observe_until_s > -math.inf:
            self.observe_until_s = -math.inf
            self.driven_m, self.turned_rad = 0.0, 0.0
            return False
        if self.driven_m >= self.step_length_m or self.turned_rad >= math.radians(self.step_turn_deg):
            self.observe_until_s = t_s + self.observe_s
            self.steps_done += 1
            return True
        return False

"""Wheel slip ratio from visual odometry against wheel odometry over a sliding window.

MER convention: ``slip = 1 - d_visual / d_wheel`` over the same time intervals, where ``d_visual`` is
the distance the rover really travelled (from VO) and ``d_wheel`` the distance the wheels claim. 0 means
no slip, 1 means the wheels spin without the rover moving; it is negative when the rover slides further
than its wheels turn (skidding downhill). Distances are accumulated over a sliding time window so single
noisy VO frames do not dominate, and the estimate is flagged invalid when the wheels have covered too
little ground in the window for the ratio to mean anything.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

_MAX_EXTRAPOLATION_S = 0.1
"""How far past the last wheel sample the odometer is extrapolated at the last speed."""


@dataclass(frozen=True)
class SlipEstimate:
    """Slip ratio over the window (``nan`` when not ``valid``) and the distances it came from."""

    ratio: float
    valid: bool
    wheel_distance_m: float
    visual_distance_m: float


@dataclass(frozen=True)
class SlipCheckpoint:
    """The estimator's windows, copied (:meth:`SlipEstimator.checkpoint`, :meth:`SlipEstimator.restore`)."""

    wheel_times: tuple[float, ...]
    wheel_odometer: tuple[float, ...]
    last_wheel_speed: float
    pairs: tuple[tuple[float, float, float], ...]


class SlipEstimator:
    """Accumulates wheel and VO distances and reports the slip ratio over the last ``window_s`` seconds."""

    def __init__(self, window_s: float = 10.0, min_wheel_distance_m: float = 0.2) -> None:
        if not window_s > 0.0:
            raise ValueError(f"SlipEstimator: window_s must be positive, got {window_s}")
        if not min_wheel_distance_m > 0.0:
            raise ValueError(f"SlipEstimator: min_wheel_distance_m must be positive, got {min_wheel_distance_m}")
        self.window_s = window_s
        self.min_wheel_distance_m = min_wheel_distance_m
        self._wheel_times: deque[float] = deque()
        self._wheel_odometer: deque[float] = deque()
        self._last_wheel_speed = 0.0
        self._pairs: deque[tuple[float, float, float]] = deque()

    def add_wheel_speed(self, t: float, v_forward: float) -> None:
        """Record a wheel forward speed sample; distance is integrated with the trapezoid rule."""
        if self._wheel_times:
            dt = t - self._wheel_times[-1]
            if dt < 0.0:
                raise ValueError(f"SlipEstimator.add_wheel_speed: time went backwards ({t} < {self._wheel_times[-1]})")
            distance = self._wheel_odometer[-1] + 0.5 * (abs(v_forward) + abs(self._last_wheel_speed)) * dt
        else:
            distance = 0.0
        self._wheel_times.append(t)
        self._wheel_odometer.append(distance)
        self._last_wheel_speed = v_forward
        keep_after = t - 2.0 * self.window_s
        while len(self._wheel_times) > 2 and self._wheel_times[1] < keep_after:
            self._wheel_times.popleft()
            self._wheel_odometer.popleft()

    def add_visual_motion(self, t_prev: float, t: float, distance_m: float) -> None:
        """Record the distance VO measured between ``t_prev`` and ``t``, paired with the wheels' distance."""
        if t <= t_prev:
            raise ValueError(f"SlipEstimator.add_visual_motion: t ({t}) must be after t_prev ({t_prev})")
        wheel_distance = self._wheel_distance_at(t) - self._wheel_distance_at(t_prev)
        if math.isnan(wheel_distance):
            return
        self._pairs.append((t, abs(distance_m), wheel_distance))
        while self._pairs and self._pairs[0][0] < t - self.window_s:
            self._pairs.popleft()

    def checkpoint(self) -> SlipCheckpoint:
        """A copy of the windows, to resume from (a restarted localiser)."""
        return SlipCheckpoint(tuple(self._wheel_times), tuple(self._wheel_odometer), self._last_wheel_speed,
                              tuple(self._pairs))

    def restore(self, checkpoint: SlipCheckpoint) -> None:
        """Take the windows of `checkpoint`; ValueError if they do not pair up."""
        if len(checkpoint.wheel_times) != len(checkpoint.wheel_odometer):
            raise ValueError(f"SlipEstimator.restore: {len(checkpoint.wheel_times)} wheel times but "
                             f"{len(checkpoint.wheel_odometer)} odometer readings")
        self._wheel_times = deque(checkpoint.wheel_times)
        self._wheel_odometer = deque(checkpoint.wheel_odometer)
        self._last_wheel_speed = checkpoint.last_wheel_speed
        self._pairs = deque(checkpoint.pairs)

    def estimate(self) -> SlipEstimate:
        """Slip ratio over the current window."""
        visual = sum(pair[1] for pair in self._pairs)
        wheel = sum(pair[2] for pair in self._pairs)
        if wheel < self.min_wheel_distance_m:
            return SlipEstimate(ratio=math.nan, valid=False, wheel_distance_m=wheel, visual_distance_m=visual)
        return SlipEstimate(ratio=1.0 - visual / wheel, valid=True, wheel_distance_m=wheel, visual_distance_m=visual)

    def _wheel_distance_at(self, t: float) -> float:
        """Wheel odometer reading at ``t`` by linear interpolation; ``nan`` outside the recorded span.

        Slightly past the last sample the reading is extrapolated at the last speed, because a VO frame
        usually arrives between two wheel samples.
        """
        times = self._wheel_times
        if not times or t < times[0] or t > times[-1] + _MAX_EXTRAPOLATION_S:
            return math.nan
        if t >= times[-1]:
            return self._wheel_odometer[-1] + abs(self._last_wheel_speed) * (t - times[-1])
        index = bisect.bisect_left(times, t)
        if times[index] == t:
            return self._wheel_odometer[index]
        t0, t1 = times[index - 1], times[index]
        d0, d1 = self._wheel_odometer[index - 1], self._wheel_odometer[index]
        return d0 + (d1 - d0) * (t - t0) / (t1 - t0)

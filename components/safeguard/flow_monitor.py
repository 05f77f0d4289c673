"""Obstacle cues from optical flow (seed paper section 4): time to contact and the balance strategy.

- Time to contact: a frame's estimate counts only while the rover is driving forward (a turning or
  stopped rover approaches nothing); a short value must be seen in `confirm_frames` consecutive frames
  (the largest of them is taken), so one bad flow field does not stop the rover, and it must fall from
  frame to frame by at least `min_closing` times the time between them: closing on a fixed obstacle
  at a steady speed, tau falls exactly as fast as time passes (Lee's tau-dot = -1), where the
  expansion a misfit of the ground's flow shows (turning, undulating ground) wanders instead; the
  monitor reports the smallest confirmed value of the last `window_s` seconds (inf when not
  approaching). `min_closing` 0 leaves the second test out.
- Balance: insects centre themselves between obstacles by equalising the flow on both sides. With
  balance = (right - left) / (right + left), more flow on the right means something near on the right:
  steer left (positive).
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class FlowFrame:
    """One flow summary as the monitor keeps it: when, the time to contact, whether it counts."""

    t_s: float
    ttc_s: float
    counts: bool


class TtcMonitor:
    """The confirmed minimum time to contact over a sliding window of flow frames."""

    def __init__(self, *, window_s: float = 0.5, confirm_frames: int = 2, min_valid_fraction: float = 0.2,
                 min_closing: float = 0.0) -> None:
        self._recent: deque[tuple[float, float]] = deque(maxlen=confirm_frames)
        self._confirmed: deque[tuple[float, float]] = deque()
        self.configure(window_s=window_s, confirm_frames=confirm_frames, min_valid_fraction=min_valid_fraction,
                       min_closing=min_closing)

    def configure(self, *, window_s: float, confirm_frames: int, min_valid_fraction: float,
                  min_closing: float) -> None:
        """Take new settings (from the next frame), keeping the frames seen: a parameter change must not
        release a confirmed time to contact."""
        if not (window_s >= 0 and math.isfinite(window_s)):
            raise ValueError(f"TtcMonitor: window_s must be a finite number >= 0, got {window_s}")
        if confirm_frames < 1:
            raise ValueError(f"TtcMonitor: confirm_frames must be >= 1, got {confirm_frames}")
        if not 0 <= min_valid_fraction <= 1:
            raise ValueError(f"TtcMonitor: min_valid_fraction must be in [0, 1], got {min_valid_fraction}")
        if not (0 <= min_closing <= 1):
            raise ValueError(f"TtcMonitor: min_closing must be in [0, 1], got {min_closing}")
        self.window_s = window_s
        self.confirm_frames = confirm_frames
        self.min_valid_fraction = min_valid_fraction
        self.min_closing = min_closing
        self._recent = deque(self._recent, maxlen=confirm_frames)

    def add(self, t_s: float, ttc_s: float, *, valid_fraction: float, approaching_possible: bool) -> float:
        """Take one frame's estimate (NaN = no estimate) and return its confirmed time to contact."""
        usable = (approaching_possible and valid_fraction >= self.min_valid_fraction
                  and math.isfinite(ttc_s) and ttc_s > 0)
        self._recent.append((t_s, ttc_s if usable else math.inf))
        confirmed = self._confirm()
        self._confirmed.append((t_s, confirmed))
        self._expire(t_s)
        return confirmed

    def _confirm(self) -> float:
        """The largest of the last `confirm_frames` estimates if each closes on the one before (no such
        check with `min_closing` 0); else inf."""
        if len(self._recent) < self.confirm_frames:
            return math.inf
        if self.min_closing > 0 and any(tau1 > tau0 - self.min_closing * (t1 - t0)
                                        for (t0, tau0), (t1, tau1) in itertools.pairwise(self._recent)):
            return math.inf
        return max(tau for _, tau in self._recent)

    def _expire(self, now_s: float) -> None:
        while self._confirmed and self._confirmed[0][0] < now_s - self.window_s:
            self._confirmed.popleft()

    def min_ttc(self, now_s: float) -> float:
        """The smallest confirmed time to contact within the window ending at `now_s`."""
        self._expire(now_s)
        return min((ttc for _, ttc in self._confirmed), default=math.inf)

    def reset(self) -> None:
        self._recent.clear()
        self._confirmed.clear()


def balance_steer(balance: float, *, gain: float = 1.0, deadband: float = 0.1) -> float:
    """Steering bias (-1..1, positive = left) from the flow balance (right - left) / (right + left):
    away from the side with more flow; zero inside the dead band (flat ground gives a little noise)."""
    if not math.isfinite(balance):
        return 0.0
    if gain < 0 or not 0 <= deadband < 1:
        raise ValueError(f"balance_steer: need gain >= 0 and deadband in [0, 1), got {gain}, {deadband}")
    magnitude = abs(balance) - deadband
    if magnitude <= 0:
        return 0.0
    return max(-1.0, min(1.0, math.copysign(gain * magnitude / (1.0 - deadband), balance)))


def free_space_steer(curvatures: list[float], free_m: list[float]) -> float:
    """Steering bias (-1..1, positive = left) from the free length of the left arcs versus the right."""
    left = [f for k, f in zip(curvatures, free_m, strict=True) if k > 1e-9]
    right = [f for k, f in zip(curvatures, free_m, strict=True) if k < -1e-9]
    if not left or not right:
        return 0.0
    free_left, free_right = sum(left) / len(left), sum(right) / len(right)
    total = free_left + free_right
    return 0.0 if total <= 0 else (free_left - free_right) / total

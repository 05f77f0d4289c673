"""A reference path as a polyline, with projection (progress, cross-track error) and pure pursuit.

Pure pursuit (Coulter 1992): aim at the point one lookahead distance further along the path than the
rover's projection on it; the arc through the rover (tangent to its heading) and that point has
curvature 2 sin(alpha) / d, where alpha is the bearing of the point from the heading and d its distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from components.frames import wrap_angle
from components.guidance.geometry import RoverPose

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Projection:
    """Where the rover stands relative to the path: arc length `s` of its nearest point, the signed
    cross-track error (positive = rover left of the path), the path heading there, the segment index."""

    s: float
    cross_track_m: float
    heading: float
    segment: int
    point: tuple[float, float]


class Path:
    """A polyline of at least one vertex (a single vertex is a point to go to)."""

    def __init__(self, vertices: list[tuple[float, float]] | FloatArray) -> None:
        pts = np.asarray(vertices, dtype=np.float64).reshape(-1, 2) if len(vertices) else np.zeros((0, 2))
        if len(pts) == 0:
            raise ValueError("Path: needs at least one vertex")
        if not np.all(np.isfinite(pts)):
            raise ValueError("Path: vertices must be finite")
        keep = np.r_[True, np.hypot(*np.diff(pts, axis=0).T) > 1e-6] if len(pts) > 1 else np.array([True])
        self.vertices = pts[keep]
        seg = np.diff(self.vertices, axis=0)
        self.segment_lengths = np.hypot(seg[:, 0], seg[:, 1]) if len(seg) else np.zeros(0)
        self.cumulative = np.r_[0.0, np.cumsum(self.segment_lengths)]

    @property
    def length(self) -> float:
        return float(self.cumulative[-1])

    @property
    def end(self) -> tuple[float, float]:
        return float(self.vertices[-1, 0]), float(self.vertices[-1, 1])

    def _segment_at(self, s: float) -> int:
        found = int(np.searchsorted(self.cumulative, s, side="right")) - 1
        return max(0, min(found, len(self.segment_lengths) - 1))

    def point_at(self, s: float) -> tuple[float, float]:
        """The point at arc length `s` (clamped to the path)."""
        if len(self.vertices) == 1:
            return self.end
        s = min(max(s, 0.0), self.length)
        i = self._segment_at(s)
        t = (s - self.cumulative[i]) / self.segment_lengths[i]
        p = self.vertices[i] + t * (self.vertices[i + 1] - self.vertices[i])
        return float(p[0]), float(p[1])

    def heading_at(self, s: float) -> float:
        """Direction of the path at arc length `s` (that of the last segment beyond the end)."""
        if len(self.vertices) == 1:
            return 0.0
        s = min(max(s, 0.0), self.length)
        i = self._segment_at(s)
        d = self.vertices[i + 1] - self.vertices[i]
        return math.atan2(d[1], d[0])

    def project(self, x: float, y: float, *, from_s: float = 0.0, window_m: float = math.inf) -> Projection:
        """The nearest point of the path to (x, y) among arc lengths [from_s, from_s + window_m], so a
        rover making progress is not pulled back to an earlier pass of a path that crosses itself."""
        if len(self.vertices) == 1:
            ex, ey = self.end
            return Projection(0.0, 0.0, math.atan2(ey - y, ex - x), 0, self.end)
        a = self.vertices[:-1]
        d = self.vertices[1:] - a
        lengths = self.segment_lengths
        t = np.clip(((x - a[:, 0]) * d[:, 0] + (y - a[:, 1]) * d[:, 1]) / lengths**2, 0.0, 1.0)
        s_seg = self.cumulative[:-1] + t * lengths
        lo, hi = from_s, from_s + window_m
        s_clamped = np.clip(s_seg, lo, hi)
        t = np.clip((s_clamped - self.cumulative[:-1]) / lengths, 0.0, 1.0)
        reachable = (self.cumulative[1:] >= lo) & (self.cumulative[:-1] <= hi)
        px = a[:, 0] + t * d[:, 0]
        py = a[:, 1] + t * d[:, 1]
        dist = np.where(reachable, np.hypot(px - x, py - y), np.inf)
        i = int(np.argmin(dist))
        heading = math.atan2(d[i, 1], d[i, 0])
        side = math.cos(heading) * (y - py[i]) - math.sin(heading) * (x - px[i])
        cross = float(math.copysign(dist[i], side)) if dist[i] > 0 else 0.0
        return Projection(float(self.cumulative[i] + t[i] * lengths[i]), cross, heading, i,
                          (float(px[i]), float(py[i])))


def pursuit_curvature(pose: RoverPose, target: tuple[float, float]) -> tuple[float, float, float]:
    """(curvature, bearing alpha, distance) of the arc from the rover to `target`, tangent to its
    heading: curvature = 2 sin(alpha) / distance (positive = left)."""
    bx, by = pose.to_body(*target)
    distance = math.hypot(bx, by)
    if distance < 1e-9:
        return 0.0, 0.0, 0.0
    alpha = math.atan2(by, bx)
    return 2.0 * math.sin(alpha) / distance, alpha, distance


@dataclass(frozen=True)
class PursuitSettings:
    """Lookahead (m), curvature limit (1/m), point-turn hysteresis (turn in place when the aim point is
    more than `turn_enter_rad` off the heading, until within `turn_exit_rad`)."""

    lookahead_m: float = 2.0
    max_curvature: float = 0.5
    turn_enter_rad: float = math.radians(50.0)
    turn_exit_rad: float = math.radians(10.0)
    window_m: float = 6.0

    def __post_init__(self) -> None:
        if not (self.lookahead_m > 0 and math.isfinite(self.lookahead_m)):
            raise ValueError(f"PursuitSettings.lookahead_m must be > 0, got {self.lookahead_m}")
        if not self.max_curvature > 0:
            raise ValueError(f"PursuitSettings.max_curvature must be > 0, got {self.max_curvature}")
        if not 0 < self.turn_exit_rad <= self.turn_enter_rad <= math.pi:
            raise ValueError("PursuitSettings: need 0 < turn_exit_rad <= turn_enter_rad <= pi")
        if not self.window_m > 0:
            raise ValueError(f"PursuitSettings.window_m must be > 0, got {self.window_m}")


@dataclass(frozen=True)
class PursuitCommand:
    """What pure pursuit asks for: `turn` in place towards `alpha`, or drive with `curvature`."""

    turn: bool
    curvature: float
    alpha: float
    aim: tuple[float, float]
    projection: Projection
    remaining_m: float


class PurePursuit:
    """Follows a `Path` with pure pursuit, remembering progress and whether it is turning in place."""

    def __init__(self, path: Path, settings: PursuitSettings | None = None) -> None:
        self.path = path
        self.settings = settings or PursuitSettings()
        self.progress_s = 0.0
        self.turning = False

    def update(self, pose: RoverPose) -> PursuitCommand:
        """The command for this control period; advances the progress along the path."""
        st = self.settings
        proj = self.path.project(pose.x, pose.y, from_s=self.progress_s, window_m=st.window_m)
        self.progress_s = max(self.progress_s, proj.s)
        aim = self.path.point_at(self.progress_s + st.lookahead_m)
        ex, ey = self.path.end
        remaining = math.hypot(ex - pose.x, ey - pose.y)
        if self.path.length - self.progress_s <= st.lookahead_m or remaining <= st.lookahead_m:
            aim = self.path.end
        curvature, alpha, _ = pursuit_curvature(pose, aim)
        if self.turning:
            self.turning = abs(alpha) > st.turn_exit_rad
        else:
            self.turning = abs(alpha) > st.turn_enter_rad
        curvature = max(-st.max_curvature, min(st.max_curvature, curvature))
        return PursuitCommand(self.turning, curvature, alpha, aim, proj, remaining)


def heading_error(pose: RoverPose, proj: Projection) -> float:
    """Rover heading minus the path heading at its projection (rad, wrapped)."""
    return wrap_angle(pose.yaw - proj.heading)

"""The run summary (`summary.json`): what the mission did, measured from the bus as a recorder sees it.

A `MissionProbe` taps the bus and keeps only what the summary needs: true and estimated poses (for
distance and position error), modes, stops, faults injected and detected, and the simulator's mission
status. Topic names are the contracts of DESIGN.md.
"""

from __future__ import annotations

import bisect
import math
from typing import Any

from fsw.msgs.foxglove import PoseInFrame
from fsw.msgs.mission import FaultDetection, FaultStatus, MissionStatus, ModeChange, StopCommanded
from fsw.msgs.nav import TargetTrack

TRUTH_POSE = "/truth/pose"
NAV_POSE = "/nav/pose"
MODE = "/fsw/mode"
FAULTS = "/sim/faults"
DETECTIONS = "/fdir/detections"
STOPS = "/fsw/stops"
MISSION = "/sim/mission"
TARGET = "/tracker/target"


class MissionProbe:
    """Bus tap collecting the mission facts the summary reports."""

    def __init__(self) -> None:
        self.truth_t: list[int] = []
        self.truth_xy: list[tuple[float, float]] = []
        self.nav: list[tuple[int, float, float]] = []
        self.modes: list[dict[str, Any]] = []
        self.stops: list[dict[str, Any]] = []
        self.faults: dict[str, dict[str, Any]] = {}
        self.detections: list[dict[str, Any]] = []
        self.mission: MissionStatus | None = None
        self.target: TargetTrack | None = None

    def record(self, topic: str, msg: Any) -> None:
        if topic == TRUTH_POSE and isinstance(msg, PoseInFrame):
            self.truth_t.append(msg.header.stamp_ns)
            self.truth_xy.append((msg.pose.position.x, msg.pose.position.y))
        elif topic == NAV_POSE and isinstance(msg, PoseInFrame):
            self.nav.append((msg.header.stamp_ns, msg.pose.position.x, msg.pose.position.y))
        elif topic == MODE and isinstance(msg, ModeChange):
            self.modes.append({"t": msg.header.stamp_ns * 1e-9, "mode": msg.mode, "navigation": msg.navigation,
                               "cause": msg.cause})
        elif topic == STOPS and isinstance(msg, StopCommanded):
            self.stops.append({"t": msg.header.stamp_ns * 1e-9, "reason": msg.reason, "source": msg.source,
                               "kind": msg.kind})
        elif topic == FAULTS and isinstance(msg, FaultStatus):
            entry = self.faults.setdefault(msg.fault_id, {"id": msg.fault_id, "kind": msg.kind,
                                                          "target": msg.target, "start_s": msg.start_s,
                                                          "end_s": msg.end_s, "params": msg.params})
            if not msg.active:
                entry["end_s"] = msg.header.stamp_ns * 1e-9
        elif topic == DETECTIONS and isinstance(msg, FaultDetection) and msg.active:
            self.detections.append({"t": msg.header.stamp_ns * 1e-9, "monitor": msg.monitor,
                                    "fault_kind": msg.fault_kind, "response": msg.response, "cause": msg.cause})
        elif topic == MISSION and isinstance(msg, MissionStatus):
            self.mission = msg
        elif topic == TARGET and isinstance(msg, TargetTrack):
            self.target = msg

    def distance_m(self) -> float:
        xy = self.truth_xy
        return sum(math.dist(xy[i], xy[i + 1]) for i in range(len(xy) - 1))

    def position_errors(self) -> list[tuple[float, float]]:
        """(time s, error m) of each estimate against the newest truth not after it."""
        errors = []
        for t, x, y in self.nav:
            j = bisect.bisect_right(self.truth_t, t) - 1
            if j >= 0:
                errors.append((t * 1e-9, math.dist((x, y), self.truth_xy[j])))
        return errors

    def faults_detected(self) -> list[dict[str, Any]]:
        """Each injected fault with its first matching detection and the latency."""
        out = []
        for fault in self.faults.values():
            match = next((d for d in self.detections
                          if d["t"] >= fault["start_s"] - 1e-9 and d["fault_kind"] == fault["kind"]), None)
            out.append({"id": fault["id"], "kind": fault["kind"], "detected": match is not None,
                        "detection_latency_s": round(match["t"] - fault["start_s"], 6) if match else None,
                        "monitor": match["monitor"] if match else None,
                        "response": match["response"] if match else None})
        return out

    def summary(self) -> dict[str, Any]:
        errors = self.position_errors()
        distance = self.distance_m()
        final = errors[-1][1] if errors else None
        mission = self.mission
        return {
            "distance_m": round(distance, 4),
            "final_position_error_m": round(final, 4) if final is not None else None,
            "position_error_pct": round(100 * final / distance, 4) if final is not None and distance > 0 else None,
            "max_position_error_m": round(max(e for _, e in errors), 4) if errors else None,
            "goal_reached": bool(mission.goal_reached) if mission else False,
            "goal_distance_m": (round(mission.goal_distance_m, 3)
                                if mission and math.isfinite(mission.goal_distance_m) else None),
            "outcome": mission.outcome if mission else "",
            "collisions": mission.collisions if mission else 0,
            "collision_log": list(mission.collision_log) if mission else [],
            "stops": self.stops,
            "faults_injected": list(self.faults.values()),
            "faults_detected": self.faults_detected(),
            "detections": self.detections,
            "mode_timeline": self.modes,
            "target_track": self._last_target_track(),
        }

    def _last_target_track(self) -> dict[str, Any] | None:
        """The science-target tracker's last word (state, box, range), or None if no tracker ran."""
        track = self.target
        if track is None:
            return None
        return {"t": track.header.stamp_ns * 1e-9, "ok": track.ok, "state": track.state,
                "bbox": [round(v, 2) for v in track.bbox], "confidence": round(track.confidence, 4),
                "range_m": round(track.range_m, 3) if math.isfinite(track.range_m) else None}

"""The run summary (`summary.json`): what the mission did, measured from the bus as a recorder sees it.

A `MissionProbe` taps the bus and keeps only what the summary needs: true and estimated poses (for
distance and position error), modes, stops, faults injected and detected, and the simulator's mission
status. Topic names are the contracts of DESIGN.md.

Faults injected into flight components on the scheduler's test port (`component_crash`,
`component_hang`, `cpu_overload`) are matched with the framework's own detection of *that* component:
its events on `/fsw/events` (`args.component` names it) and its entry in the periodic `/fsw/health`
reports (state, failure, restart and overrun counters), through `COMPONENT_FAULT_DETECTION`. Other
faults are matched with FDIR's detections of the same fault kind.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any

from fsw.msgs.core import Event, HealthReport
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
EVENTS = "/fsw/events"
HEALTH = "/fsw/health"
FRAMEWORK_SOURCE = "fsw"


@dataclass(frozen=True)
class ComponentDetection:
    """What counts as the framework detecting a fault injected into a component: one of its events
    naming the component, a health report showing it in one of `states`, or one of its health
    `counters` above the value it had when the fault started. `fdir_kinds`: the FDIR fault kinds whose
    detection is FDIR's answer to it (reported as the response)."""

    events: frozenset[str]
    states: frozenset[str]
    counters: tuple[str, ...]
    fdir_kinds: frozenset[str]


COMPONENT_FAULT_DETECTION: dict[str, ComponentDetection] = {
    "component_crash": ComponentDetection(
        events=frozenset({"component_failed", "component_restarted"}),
        states=frozenset({"FAILED"}), counters=("failures", "restarts"),
        fdir_kinds=frozenset({"component_failure"})),
    "component_hang": ComponentDetection(
        events=frozenset({"component_late", "component_hung", "rate_group_overrun"}),
        states=frozenset({"FAILED"}), counters=("overruns", "failures"),
        fdir_kinds=frozenset({"component_hang", "rate_group_overrun"})),
    "cpu_overload": ComponentDetection(
        events=frozenset({"rate_group_overrun"}), states=frozenset(), counters=("overruns",),
        fdir_kinds=frozenset({"rate_group_overrun"})),
}
"""Fault kind (scenario) -> the framework's detection of it in the targeted component (the scheduler's
events: `component_failed` for a crash, `component_late` then `component_hung` for a step that does not
return, `rate_group_overrun` naming the slowest component)."""

HEALTH_COUNTERS = ("failures", "restarts", "overruns")
INTERRUPTED_EVENT = "part_interrupted"
"""Event id (args `part`, `signal`) with which a part of a split run says a signal stopped it."""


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
        self.component_events: list[tuple[float, str, str]] = []
        """(t, component, event id) of the framework's events naming a component."""
        self.health: dict[str, list[tuple[float, str, dict[str, int]]]] = {}
        """component -> (t, state, counters) of every health report that lists it."""
        self.last_errors: dict[str, str] = {}
        self.interruptions: list[tuple[str, str]] = []
        """(part, signal name) of each part of a split run that a signal stopped."""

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
        elif topic == EVENTS and isinstance(msg, Event):
            if msg.event_id == INTERRUPTED_EVENT and msg.header.source == FRAMEWORK_SOURCE:
                self.interruptions.append((str(msg.args.get("part", "")), str(msg.args.get("signal", ""))))
            component = msg.args.get("component") if msg.header.source == FRAMEWORK_SOURCE else None
            if isinstance(component, str):
                self.component_events.append((msg.header.stamp_ns * 1e-9, component, msg.event_id))
                error = msg.args.get("error")
                if isinstance(error, str):
                    self.last_errors[component] = error
        elif topic == HEALTH and isinstance(msg, HealthReport):
            t = msg.header.stamp_ns * 1e-9
            for c in msg.components:
                self.health.setdefault(c.name, []).append(
                    (t, c.state, {k: int(getattr(c, k)) for k in HEALTH_COUNTERS}))

    def components_from_health(self) -> dict[str, dict[str, Any]]:
        """Each component's state and counters in the last health report that lists it, with its last
        error from the framework's events: the run's components as a process that runs none sees them."""
        out: dict[str, dict[str, Any]] = {}
        for name, reports in self.health.items():
            _, state, counters = reports[-1]
            out[name] = {"state": state, **counters, "last_error": self.last_errors.get(name)}
        return out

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
        """Each injected fault with its first matching detection and the latency: the framework's
        detection of the targeted component for component faults, FDIR's of the same kind otherwise."""
        out = []
        for fault in self.faults.values():
            rule = COMPONENT_FAULT_DETECTION.get(fault["kind"])
            if rule is not None:
                out.append(self._component_fault_detected(fault, rule))
                continue
            match = next((d for d in self.detections
                          if d["t"] >= fault["start_s"] - 1e-9 and d["fault_kind"] == fault["kind"]), None)
            out.append({"id": fault["id"], "kind": fault["kind"], "detected": match is not None,
                        "detection_latency_s": round(match["t"] - fault["start_s"], 6) if match else None,
                        "monitor": match["monitor"] if match else None,
                        "response": match["response"] if match else None, "detected_by": "fdir" if match else None})
        return out

    def _component_fault_detected(self, fault: dict[str, Any], rule: ComponentDetection) -> dict[str, Any]:
        """The first framework detection of the fault's target component at or after the fault's start."""
        start, target = float(fault["start_s"]), fault["target"]
        found: list[tuple[float, str]] = [(t, event_id) for t, component, event_id in self.component_events
                                          if component == target and event_id in rule.events and t >= start - 1e-9]
        reports = self.health.get(target, [])
        before = [counters for t, _, counters in reports if t < start - 1e-9]
        baseline = before[-1] if before else dict.fromkeys(HEALTH_COUNTERS, 0)
        for t, state, counters in reports:
            if t < start - 1e-9:
                continue
            if state in rule.states:
                found.append((t, f"health: {state}"))
                break
            grown = [k for k in rule.counters if counters.get(k, 0) > baseline.get(k, 0)]
            if grown:
                found.append((t, f"health: {grown[0]} {baseline.get(grown[0], 0)} -> {counters[grown[0]]}"))
                break
        first = min(found) if found else None
        return {"id": fault["id"], "kind": fault["kind"], "component": target, "detected": first is not None,
                "detection_latency_s": round(first[0] - start, 6) if first else None,
                "monitor": first[1] if first else None, "response": self._fdir_response(start, rule.fdir_kinds),
                "detected_by": "framework" if first else None}

    def _fdir_response(self, start_s: float, kinds: frozenset[str]) -> str | None:
        """FDIR's response to its first detection of one of `kinds` at or after `start_s` (None if none)."""
        return next((d["response"] for d in self.detections
                     if d["t"] >= start_s - 1e-9 and d["fault_kind"] in kinds), None)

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
            "has_goal": mission is not None and math.isfinite(mission.goal_distance_m),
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

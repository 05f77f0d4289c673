"""summary.json matches each fault injected into a flight component with the framework's detection of
that component (fsw.summary.MissionProbe): its events naming the component, or its health entry."""

from __future__ import annotations

from fsw.messages import Header
from fsw.msgs.core import ComponentHealth, Event, HealthReport
from fsw.msgs.mission import FaultDetection, FaultStatus
from fsw.summary import MissionProbe
from hil_sim.faults import COMPONENT_FAULT_KIND

S = 1_000_000_000


def inject(probe: MissionProbe, kind: str, target: str, start_s: float) -> None:
    probe.record("/sim/faults", FaultStatus(header=Header(stamp_ns=int(start_s * S), source="sim"),
                                            fault_id=f"{kind}-0", kind=kind, target=target, active=True,
                                            start_s=start_s))


def framework_event(probe: MissionProbe, t_s: float, event_id: str, component: str, source: str = "fsw") -> None:
    probe.record("/fsw/events", Event(header=Header(stamp_ns=int(t_s * S), source=source), event_id=event_id,
                                      args={"component": component, "error": "InjectedCrash: boom"}))


def health(probe: MissionProbe, t_s: float, **entries: tuple[str, int, int, int]) -> None:
    components = [ComponentHealth(name=name, group="nav", state=state, steps=10, last_step_ns=0, failures=failures,
                                  restarts=restarts, overruns=overruns)
                  for name, (state, failures, restarts, overruns) in entries.items()]
    probe.record("/fsw/health", HealthReport(header=Header(stamp_ns=int(t_s * S), source="fsw"),
                                             components=components, group_overruns={}))


def only(probe: MissionProbe) -> dict:
    (entry,) = probe.summary()["faults_detected"]
    return entry


def test_a_crash_is_detected_by_the_framework_failing_that_component():
    probe = MissionProbe()
    inject(probe, "component_crash", "loc", 20.0)
    framework_event(probe, 20.02, "component_failed", "loc")
    entry = only(probe)
    assert entry["detected"] and entry["detected_by"] == "framework" and entry["component"] == "loc"
    assert entry["detection_latency_s"] == 0.02 and entry["monitor"] == "component_failed"


def test_the_failure_of_another_component_or_an_event_not_from_the_framework_is_no_detection():
    probe = MissionProbe()
    inject(probe, "component_crash", "loc", 20.0)
    framework_event(probe, 20.02, "component_failed", "vo")
    framework_event(probe, 20.03, "component_failed", "loc", source="guidance")
    framework_event(probe, 19.0, "component_failed", "loc")
    assert not only(probe)["detected"]


def test_a_crash_seen_only_in_the_health_reports_is_detected_there():
    probe = MissionProbe()
    health(probe, 19.0, fdir=("OK", 0, 0, 0))
    inject(probe, "component_crash", "fdir", 19.5)
    health(probe, 20.0, fdir=("OK", 0, 0, 0))
    health(probe, 21.0, fdir=("OK", 1, 1, 0))
    entry = only(probe)
    assert entry["detected"] and entry["detection_latency_s"] == 1.5
    assert entry["monitor"] == "health: failures 0 -> 1"


def test_a_hang_is_detected_by_the_overrun_of_that_component_and_fdir_answer_is_the_response():
    probe = MissionProbe()
    inject(probe, "component_hang", "of", 20.0)
    framework_event(probe, 20.01, "rate_group_overrun", "of")
    probe.record("/fdir/detections", FaultDetection(header=Header(stamp_ns=21 * S, source="fdir"), monitor="overrun",
                                                     fault_kind="rate_group_overrun", response="degrade"))
    entry = only(probe)
    assert entry["detected"] and entry["monitor"] == "rate_group_overrun" and entry["response"] == "degrade"


def test_a_slow_component_is_detected_by_its_overrun_counter_growing_after_the_fault():
    probe = MissionProbe()
    health(probe, 19.0, vo=("OK", 0, 0, 4))
    inject(probe, "cpu_overload", "vo", 19.5)
    health(probe, 20.0, vo=("OK", 0, 0, 4))
    assert not only(probe)["detected"]
    health(probe, 21.0, vo=("OK", 0, 0, 9))
    assert only(probe)["detection_latency_s"] == 1.5


def test_every_component_fault_kind_of_the_simulator_has_a_detection_rule():
    from fsw.summary import COMPONENT_FAULT_DETECTION

    assert set(COMPONENT_FAULT_KIND) <= set(COMPONENT_FAULT_DETECTION)


def test_other_faults_are_still_matched_with_fdir_detections_of_their_kind():
    probe = MissionProbe()
    inject(probe, "imu_dropout", "", 5.0)
    probe.record("/fdir/detections", FaultDetection(header=Header(stamp_ns=6 * S, source="fdir"), monitor="imu",
                                                     fault_kind="imu_dropout", response="hold"))
    entry = only(probe)
    assert entry["detected"] and entry["detected_by"] == "fdir" and entry["detection_latency_s"] == 1.0


def test_a_hang_is_detected_when_the_framework_finds_that_component_late_or_hung():
    probe = MissionProbe()
    inject(probe, "component_hang", "fdir", 20.0)
    framework_event(probe, 20.5, "component_hung", "fdir")
    framework_event(probe, 20.2, "component_late", "fdir")
    entry = only(probe)
    assert entry["detected"] and entry["monitor"] == "component_late" and entry["detection_latency_s"] == 0.2

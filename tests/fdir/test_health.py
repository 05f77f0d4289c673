"""Health monitor: heartbeats (warn, fatal), failures, restarts, overruns, and the built-in actionpoints."""

from __future__ import annotations

from fdir import config
from fdir.engine import FdirEngine
from fdir.health import HealthConfig, HealthMonitor
from fdir.responses import DecisionKind, Response
from fsw.messages import Header
from fsw.msgs.core import ComponentHealth, Event, HealthReport


def comp(name: str, steps: int, state: str = "OK", restarts: int = 0) -> ComponentHealth:
    return ComponentHealth(name=name, group="nav", state=state, steps=steps, last_step_ns=0, failures=0,
                           restarts=restarts, overruns=0)


def report(t_s: float, comps: list[ComponentHealth], overruns: int = 0) -> HealthReport:
    return HealthReport(header=Header(stamp_ns=round(t_s * 1e9), source="fsw"), components=comps,
                        group_overruns={"nav": overruns})


def event(t_s: float, event_id: str, **args) -> Event:
    return Event(header=Header(stamp_ns=round(t_s * 1e9), source="fsw"), event_id=event_id, args=args)


def as_dict(samples):
    return dict(samples)


def test_heartbeat_warn_then_fatal_then_recovery():
    mon = HealthMonitor(HealthConfig(warn_reports=2, fatal_reports=4), self_name="fdir")
    kinds = []
    missed = []
    steps = [10, 20, 20, 20, 20, 20, 30]
    for i, s in enumerate(steps):
        samples, notices = mon.take_report(report(i, [comp("loc", s), comp("fdir", 0)]))
        kinds += [n.kind for n in notices]
        missed.append(as_dict(samples)["fsw.missed_reports_max"])
    assert missed == [0, 0, 1, 2, 3, 4, 0]
    assert kinds == ["heartbeat_warn", "heartbeat_fatal", "recovered"]
    assert "loc" not in mon.detail(["fsw.missed_reports_max"])


def test_failed_component_from_event_at_once_and_critical_only_when_listed():
    mon = HealthMonitor(HealthConfig(critical=("guidance",)))
    mon.take_report(report(0, [comp("guidance", 5), comp("logger", 5)]))
    samples, notices = mon.take_event(event(0.3, "component_failed", component="logger"))
    assert as_dict(samples) == {"fsw.failed_components": 1, "fsw.critical_failed": 0}
    assert [n.kind for n in notices] == ["failed"]
    samples, _ = mon.take_event(event(0.4, "component_failed", component="guidance"))
    assert as_dict(samples) == {"fsw.failed_components": 2, "fsw.critical_failed": 1}
    assert "guidance [critical]" in mon.detail(["fsw.critical_failed"])
    failed = [comp("guidance", 5, "FAILED"), comp("logger", 5, "FAILED")]
    samples, notices = mon.take_report(report(1, failed))
    assert as_dict(samples)["fsw.missed_reports_max"] == 0 and notices == []
    samples, notices = mon.take_event(event(1.5, "component_restarted", component="guidance"))
    assert as_dict(samples)["fsw.critical_failed"] == 0 and [n.kind for n in notices] == ["restarted"]
    _, notices = mon.take_report(report(2, [comp("guidance", 6, restarts=1), comp("logger", 5, "FAILED")]))
    assert notices == []


def test_disabled_and_ignored_components_are_not_judged():
    mon = HealthMonitor(HealthConfig(warn_reports=1, fatal_reports=2, ignore=("replay",)))
    for i in range(4):
        samples, notices = mon.take_report(report(i, [comp("cam", 3, "DISABLED"), comp("replay", 1)]))
        assert as_dict(samples)["fsw.missed_reports_max"] == 0 and notices == []


def test_overruns_from_reports_and_events_are_not_double_counted():
    mon = HealthMonitor(HealthConfig())
    mon.take_report(report(0, [], overruns=0))
    mon.take_event(event(0.5, "rate_group_overrun", group="nav"))
    mon.take_event(event(0.6, "rate_group_overrun", group="nav"))
    samples, _ = mon.take_report(report(1, [], overruns=3))
    assert as_dict(samples)["fsw.new_overruns"] == 3 and as_dict(samples)["fsw.overruns"] == 3
    samples, _ = mon.take_report(report(2, [], overruns=3))
    assert as_dict(samples)["fsw.new_overruns"] == 0


HEALTH_ONLY = """
[health]
warn_reports = 2
fatal_reports = 4
critical = ["loc"]
overrun_reports = 2
"""


def test_builtin_actionpoints_trip_warn_then_stop_and_safe_mode_on_critical_failure():
    """A non-critical component that stops stepping: warn, then stop; a critical one failing: safe_mode."""
    e = FdirEngine(config.loads(HEALTH_ONLY), self_name="fdir")
    levels = []
    for i, s in enumerate([1, 2, 2, 2, 2, 2]):
        e.take_health(report(i, [comp("logger", s), comp("loc", i)]))
        e.evaluate(float(i))
        levels.append(e.responses.level)
    assert levels == [Response.NONE] * 3 + [Response.WARN, Response.WARN, Response.STOP]
    assert "not stepping: logger (4 reports)" in e.responses.active["health_heartbeat_fatal"].cause
    e.take_event(event(6.1, "component_failed", component="loc"))
    d = e.evaluate(6.1)
    trips = {x.actionpoint: x for x in d if x.kind is DecisionKind.TRIP}
    assert set(trips) == {"health_component_failed", "health_critical_failed"}
    assert "failed: loc [critical]" in trips["health_critical_failed"].cause
    assert e.responses.level is Response.SAFE_MODE


def test_persisting_overruns_trip_the_overrun_response():
    e = FdirEngine(config.loads(HEALTH_ONLY))
    for i, total in enumerate([0, 1, 1, 2, 3]):
        e.take_health(report(i, [], overruns=total))
        e.evaluate(float(i))
        assert e.responses.is_active("health_overrun") is (i == 4)
    assert e.responses.level is Response.WARN
    e.take_health(report(5, [], overruns=3))
    d = e.evaluate(5.0)
    assert any(x.kind is DecisionKind.CLEAR and x.actionpoint == "health_overrun" for x in d)


def test_a_critical_component_dead_by_heartbeat_counts_as_critically_failed():
    e = FdirEngine(config.loads(HEALTH_ONLY))
    for i in range(6):
        e.take_health(report(i, [comp("loc", 7)]))
        e.evaluate(float(i))
    assert e.responses.level is Response.SAFE_MODE
    assert set(e.responses.active) == {"health_heartbeat_warn", "health_heartbeat_fatal",
                                       "health_critical_failed"}

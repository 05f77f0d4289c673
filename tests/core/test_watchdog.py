"""Who watches the watcher: the framework's health path detects a failed or hung critical component (FDIR
by default) and safe-stops the rover; restarts resume from the component's last good snapshot."""

from __future__ import annotations

import json
from pathlib import Path

import msgspec
import pytest

from bus.inprocess import InProcessBus
from fdir.component import FdirManager
from fsw.cli import main
from fsw.clock import SimClock
from fsw.component import Component, Output
from fsw.context import StepContext
from fsw.deployment import loads
from fsw.msgs.core import Command, ComponentFault, Event, HealthReport, Severity
from fsw.msgs.mission import StopCommanded
from fsw.msgs.vehicle import LocomotionCommand
from fsw.params import NoParams
from fsw.scheduler import (
    FAULT_PORT_TOPIC,
    HEALTH_TOPIC,
    SAFE_STOP_KIND,
    STOPS_TOPIC,
    RateGroupSpec,
    RestartPolicy,
    Scheduler,
)
from fsw.telemetry_file import TelemetryFile
from fsw.testing import ComponentHarness

REPO = Path(__file__).resolve().parents[2]
MOTION = "/vehicle/locomotion_cmd"
GROUPS = [RateGroupSpec("ctrl", 10), RateGroupSpec("nav", 50)]


class Driver(Component):
    """Commands a constant drive every step, as guidance does."""

    cmd = Output(LocomotionCommand, topic=MOTION)

    def step(self, ctx: StepContext) -> None:
        ctx.emit(self.cmd, LocomotionCommand(mode="drive", speed_m_s=0.2))


class Idle(Component):
    def step(self, ctx: StepContext) -> None:
        pass


class Count(msgspec.Struct, frozen=True):
    value: int


class Counter(Component):
    """Counts its steps; its state survives a restart through snapshot/restore."""

    def __init__(self, name: str, params: NoParams) -> None:
        super().__init__(name, params)
        self.value = 0

    def step(self, ctx: StepContext) -> None:
        self.value += 1

    def snapshot(self) -> Count:
        return Count(self.value)

    def restore(self, state: msgspec.Struct) -> None:
        if not isinstance(state, Count) or state.value < 0:
            raise ValueError(f"not a usable Count: {state!r}")
        self.value = state.value


def rover(critical_policy: RestartPolicy | None = None, **kw: object) -> tuple[Scheduler, InProcessBus, list]:
    """FDIR (ctrl, 10 Hz) and a driver (nav, 50 Hz), fault port open; every message seen, in order."""
    bus = InProcessBus()
    seen: list = []
    bus.tap(lambda t, m: seen.append((t, m)))
    sched = Scheduler(bus, base_rate_hz=100, groups=GROUPS, clock=SimClock(), allow_fault_injection=True,
                      **kw)  # type: ignore[arg-type]
    sched.add(FdirManager("fdir", FdirManager.params_type()), group="ctrl",
              restart=critical_policy or RestartPolicy("on_failure", max_restarts=2, delay_s=0.5),
              factory=lambda params: FdirManager("fdir", params))
    sched.add(Driver("guidance", NoParams()), group="nav")
    return sched, bus, seen


def events(seen: list, event_id: str) -> list[Event]:
    return [m for _, m in seen if isinstance(m, Event) and m.event_id == event_id]


def framework_stops(seen: list) -> list[StopCommanded]:
    """Stops the framework commanded (FDIR's own, e.g. on unconnected inputs, are not what is tested)."""
    return [m for t, m in seen if t == STOPS_TOPIC and m.source == "fsw"]


def motion_after(seen: list, stamp_ns: int) -> list[LocomotionCommand]:
    return [m for t, m in seen if t == MOTION and m.header.stamp_ns > stamp_ns]


def test_fdir_is_critical_by_default_and_a_deployment_can_name_others() -> None:
    sched, _, _ = rover()
    assert FdirManager.critical and sched.runners["fdir"].critical and not sched.runners["guidance"].critical
    text = (REPO / "fsw/deployments/toy.toml").read_text().replace(
        'name = "integrator"\ntype = "example.integrator"',
        'name = "integrator"\ntype = "example.integrator"\ncritical = true')
    dep = loads(text, source="toy-critical")
    assert dep.plan("integrator").restart.critical is True and dep.plan("counter").restart.critical is None
    plan = dep.plan("integrator")
    runner = sched.add(plan.build(), group="ctrl", restart=plan.restart)
    assert runner.critical


def test_fdir_failed_after_its_restarts_safe_stops_the_rover() -> None:
    sched, bus, seen = rover()
    sched.run(1.0)
    assert len([1 for t, _ in seen if t == MOTION]) == 50
    bus.publish(FAULT_PORT_TOPIC, ComponentFault(component="fdir", kind="crash"))
    sched.run(5.0)
    fdir = sched.runners["fdir"]
    assert str(fdir.state) == "FAILED" and fdir.restarts == 2 and fdir.failures == 3
    stops = framework_stops(seen)
    assert len(stops) == 1 and isinstance(stops[0], StopCommanded)
    stop = stops[0]
    assert stop.kind == SAFE_STOP_KIND == "framework_safe_stop" and stop.source == "fsw"
    assert "fdir" in stop.reason and "failed after 2 restarts" in stop.reason
    # Crash at 1.0 s, restarts 0.5 s apart: the third failure (no restart left) is at 2.0 s.
    assert stop.header.stamp_ns == 2_000_000_000
    (fatal,) = events(seen, "safe_stop")
    assert fatal.severity == "FATAL" and fatal.args["component"] == "fdir" and fatal.args["fault"] == "crash"
    assert fatal.args["inhibited"] == ["guidance"] and "fdir" in fatal.message
    failed = events(seen, "component_failed")
    assert len(failed) == 3 and all(e.args["component"] == "fdir" and e.args["fault"] == "crash" for e in failed)
    assert motion_after(seen, stop.header.stamp_ns) == []
    assert str(sched.runners["guidance"].state) == "INHIBITED"
    health = [m for t, m in seen if t == HEALTH_TOPIC and isinstance(m, HealthReport)][-1]
    assert {c.name: c.state for c in health.components} == {"fdir": "FAILED", "guidance": "INHIBITED"}


def test_hung_fdir_is_detected_within_its_fatal_cycles_and_safe_stops_the_rover() -> None:
    sched, bus, seen = rover()
    sched.run(1.0)
    bus.publish(FAULT_PORT_TOPIC, ComponentFault(component="fdir", kind="hang"))
    sched.run(3.0)
    late, hung = events(seen, "component_late")[0], events(seen, "component_hung")[0]
    # Restarted (0.5 s later, twice), it hangs again each time: one stop, a FATAL event per hang.
    assert len(events(seen, "component_hung")) == 3
    (stop,) = framework_stops(seen)
    # FDIR runs at 10 Hz: late after 3 cycles without a completed step, hung after 5 (0.5 s).
    assert late.header.stamp_ns == 1_200_000_000 and late.args["cycles"] == 3
    assert hung.header.stamp_ns == stop.header.stamp_ns == 1_400_000_000
    assert hung.severity == "FATAL"
    assert (hung.args["component"], hung.args["fault"], hung.args["critical"]) == ("fdir", "hang", True)
    assert stop.kind == "framework_safe_stop" and "'fdir' is hung" in stop.reason
    (fatal,) = events(seen, "safe_stop")
    assert fatal.severity == "FATAL" and fatal.args["fault"] == "hang" and fatal.args["component"] == "fdir"
    assert motion_after(seen, stop.header.stamp_ns) == []
    assert "hung: no step completed in 5 cycles" in sched.runners["fdir"].last_error


def test_a_non_critical_component_failing_or_hanging_does_not_stop_the_rover() -> None:
    sched, bus, seen = rover()
    sched.add(Idle("camera", NoParams()), group="nav", restart=RestartPolicy("never"))
    sched.add(Idle("tracker", NoParams()), group="nav", restart=RestartPolicy("never"))
    sched.run(0.5)
    bus.publish(FAULT_PORT_TOPIC, ComponentFault(component="camera", kind="crash"))
    bus.publish(FAULT_PORT_TOPIC, ComponentFault(component="tracker", kind="hang"))
    sched.run(1.0)
    assert str(sched.runners["camera"].state) == str(sched.runners["tracker"].state) == "FAILED"
    assert events(seen, "component_hung")[0].args["component"] == "tracker"
    assert not framework_stops(seen) and not events(seen, "safe_stop")
    assert len(motion_after(seen, 1_000_000_000)) == 24  # every 20 ms to the end (1.48 s)


def test_a_deployment_can_turn_fdir_critical_off() -> None:
    sched, bus, seen = rover(RestartPolicy("never", critical=False))
    sched.run(0.5)
    bus.publish(FAULT_PORT_TOPIC, ComponentFault(component="fdir", kind="crash"))
    sched.run(1.0)
    assert str(sched.runners["fdir"].state) == "FAILED" and not events(seen, "safe_stop")


def test_the_ground_can_enable_an_inhibited_component_again() -> None:
    sched, bus, seen = rover(RestartPolicy("never"))
    sched.run(0.5)
    bus.publish(FAULT_PORT_TOPIC, ComponentFault(component="fdir", kind="crash"))
    sched.run(0.5)
    assert str(sched.runners["guidance"].state) == "INHIBITED" and len(sched.safe_stops) == 1
    bus.publish("/cmd", Command(opcode="fsw.ENABLE", args={"component": "guidance"}, cmd_seq=1))
    sched.run(0.5)
    assert str(sched.runners["guidance"].state) == "OK"
    assert len(motion_after(seen, 1_000_000_000)) > 20 and len(sched.safe_stops) == 1


def test_a_hung_component_is_failed_then_restarted_once_the_hang_clears() -> None:
    h = ComponentHarness(Counter, rate_hz=10, restart=RestartPolicy("on_failure", max_restarts=1, delay_s=0.5),
                         allow_fault_injection=True)
    h.step(10)
    h.inject("hang")
    h.step(5)
    assert str(h.runner.state) == "FAILED" and h.runner.steps == 10
    watchdog = [e for e in h.events(min_severity=Severity.WARNING_HI) if e.event_id != "rate_group_overrun"]
    assert [(e.event_id, e.severity, e.header.stamp_ns) for e in watchdog] == [
        ("component_late", "WARNING_HI", 1_200_000_000), ("component_hung", "FATAL", 1_400_000_000)]
    h.inject("clear")
    h.step(10)
    assert str(h.runner.state) == "OK" and h.runner.restarts == 1
    # Hung at 1.4 s, restarted 0.5 s later (1.9 s) from its count of 10, then 6 steps to 2.4 s.
    assert h.component.value == 16


def test_harness_restart_resumes_from_the_last_good_snapshot() -> None:
    h = ComponentHarness(Counter, rate_hz=10, restart=RestartPolicy("on_failure", max_restarts=2, delay_s=0.3),
                         allow_fault_injection=True)
    h.step(7)
    assert h.snapshot == Count(7)
    h.inject("crash")
    h.step(1)
    h.inject("clear")
    h.step(4)
    (resumed,) = h.events("component_resumed")
    assert resumed.args["snapshot_t"] == pytest.approx(0.6)
    assert h.runner.restarts == 1 and h.component.value == 7 + 2 and h.snapshot == Count(9)
    h.restart(warm=True)
    h.step()
    assert h.component.value == 10
    h.restart(warm=False)
    h.step()
    assert h.component.value == 1


def test_a_snapshot_that_cannot_be_restored_restarts_from_scratch() -> None:
    h = ComponentHarness(Counter, rate_hz=10, restart=RestartPolicy("on_failure", delay_s=0.0),
                         allow_fault_injection=True)
    h.step(3)
    h.runner.snapshot = Count(-1)
    h.restart()
    h.step()
    (refused,) = h.events("component_restore_failed")
    assert "from scratch" in refused.message and "not a usable Count" in refused.message
    assert h.component.value == 1 and str(h.runner.state) == "OK"


def test_a_restored_state_that_fails_again_before_a_good_step_is_dropped() -> None:
    h = ComponentHarness(Counter, rate_hz=10, restart=RestartPolicy("on_failure", max_restarts=3, delay_s=0.0),
                         allow_fault_injection=True)
    h.step(4)
    h.inject("crash")
    h.step(3)
    h.inject("clear")
    h.step(2)
    # First restart resumed from 4 and crashed at once: the state was dropped, the next restarts are cold.
    assert "the state it resumed from is dropped" in h.events("component_failed")[1].message
    assert h.component.value == 2 and h.runner.restarts == 3


@pytest.mark.slow
def test_fsw_run_with_fdir_crashed_ends_in_a_framework_safe_stop(tmp_path: Path) -> None:
    """`fsw run --scenario flat --duration 20` with a `component_crash` of `fdir` from 0.5 s (no end)."""
    scenario = tmp_path / "fdir_crash.toml"
    scenario.write_text((REPO / "hil_sim/scenarios/flat.toml").read_text().replace('deployment = "sil"',
                                                                                   'deployment = "sil_test"')
                        + '\n[[faults]]\nkind = "component_crash"\ntarget = "fdir"\nstart_s = 0.5\n')
    out = tmp_path / "run"
    main(["run", "--scenario", str(scenario), "--duration", "20", "--out", str(out), "--no-progress"])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["components"]["fdir"]["state"] == "FAILED"
    assert summary["components"]["guidance"]["state"] == "INHIBITED"
    (stop,) = [s for s in summary["stops"] if s["kind"] == "framework_safe_stop"]
    assert stop["source"] == "fsw" and "'fdir' failed after 3 restarts" in stop["reason"]
    # Crash at 0.5 s; restarts 1 s apart (the deployment's policy): the fourth failure is at 3.5 s.
    assert stop["t"] == pytest.approx(3.5, abs=0.11)
    stop_ns = round(stop["t"] * 1e9)
    telemetry = TelemetryFile(out / "telemetry.mcap")
    motion = [log_time for _, _, log_time, _, _ in telemetry.iter_records([MOTION])]
    assert motion and max(motion) <= stop_ns
    safe_stops = [json.loads(data) for _, _, _, _, data in telemetry.iter_records(["/fsw/events"])
                  if b'"safe_stop"' in data]
    assert [(e["severity"], e["args"]["component"], e["args"]["fault"]) for e in safe_stops] == [
        ("FATAL", "fdir", "crash")]
    # The motor controllers' command watchdog (hil_sim) stops the wheels once commands stop: the rover
    # does not drive on (measured: at rest 1.5 s after the stop, 0.69 m from the start, goal at 1.2 m).
    truth = [(log_time, json.loads(data)["pose"]["position"])
             for _, _, log_time, _, data in telemetry.iter_records(["/truth/pose"])]
    at_rest = [(p["x"], p["y"]) for log_time, p in truth if log_time >= stop_ns + 3_000_000_000]
    assert at_rest and max(abs(x - at_rest[-1][0]) + abs(y - at_rest[-1][1]) for x, y in at_rest) < 0.01
    assert summary["goal_reached"] is False

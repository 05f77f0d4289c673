"""FdirManager through the harness and a real scheduler: same-step stops, degrade, clears, health."""

from __future__ import annotations

import ast
import json
import math
from pathlib import Path

import pytest

from bus.inprocess import InProcessBus
from fdir.component import FdirManager
from fsw.clock import SimClock
from fsw.component import Component, Telemetry
from fsw.context import StepContext
from fsw.msgs.core import ComponentHealth, HealthReport, TelemetryFrame
from fsw.msgs.fdir import FdirResponse
from fsw.msgs.mission import FaultDetection, StopCommanded
from fsw.scheduler import RateGroupSpec, RestartPolicy, Scheduler
from fsw.testing import ComponentHarness

NOMINAL = {
    "guidance": {"tilt_deg": 3.0, "cross_track_m": 0.1},
    "loc": {"slip": 0.05, "pos_std_m": 0.2, "pos_std_pct": 1.0, "nis": 2.0, "imu_age_s": 0.01},
    "safeguard": {"ttc_s": math.inf},
    "camera": {"left_ok": True, "right_ok": True, "left_frozen": False, "right_frozen": False},
    "can": {"bus_ok": True, "rx_age_s": 0.01, "stalled_wheels": 0},
}


def harness(**params) -> ComponentHarness:
    return ComponentHarness(FdirManager, params=params, rate_hz=10, name="fdir")


def send_nominal(h: ComponentHarness, **changes: dict) -> None:
    for component, values in NOMINAL.items():
        values = {**values, **changes.get(component, {})}
        h.send("telemetry", TelemetryFrame(component=component, values=values))


def run_nominal(h: ComponentHarness, steps: int, **changes: dict) -> None:
    for _ in range(steps):
        send_nominal(h, **changes)
        h.step()


def now_ns(h: ComponentHarness) -> int:
    return h.scheduler.tick * h.scheduler.base_period_ns


def test_nominal_telemetry_trips_nothing_for_ten_seconds():
    h = harness()
    run_nominal(h, 100)
    assert h.outputs("detections") == [] and h.outputs("stops") == []
    assert set(h.telemetry("active_response")) == {"none"} and h.telemetry("trips")[-1] == 0
    assert len(h.outputs("response")) == 100


def test_tilt_stops_the_rover_in_the_same_step_as_the_breaching_sample():
    h = harness()
    run_nominal(h, 3)
    send_nominal(h, guidance={"tilt_deg": 31.0})
    h.step()
    assert h.outputs("stops") == []
    t_breach = now_ns(h)
    send_nominal(h, guidance={"tilt_deg": 31.0})
    h.step()
    stops = h.outputs("stops")
    assert len(stops) == 1 and isinstance(stops[0], StopCommanded)
    assert stops[0].header.stamp_ns == t_breach and stops[0].source == "fdir" and stops[0].kind == "excessive_tilt"
    assert "tilt_stop" in stops[0].reason and "guidance.tilt_deg=31.0" in stops[0].reason
    status: FdirResponse = h.last("response")
    assert status.header.stamp_ns == t_breach
    assert status.response == "stop" and status.stop_requested and status.actionpoint == "tilt_stop"
    assert status.fault_kind == "excessive_tilt" and [a.actionpoint for a in status.active] == ["tilt_stop"]
    detection: FaultDetection = h.last("detections")
    assert detection.monitor == "tilt_stop" and detection.response == "stop" and detection.active
    assert detection.fault_kind == "excessive_tilt" and detection.header.stamp_ns == t_breach
    trip_events = h.events("fdir_trip")
    assert trip_events and trip_events[0].args["actionpoint"] == "tilt_stop"
    assert "guidance.tilt_deg=31.0" in trip_events[0].args["cause"]
    assert h.events("fdir_escalate")[0].args["response"] == "stop"


@pytest.mark.parametrize(("pos_std_m", "pos_std_pct", "stops"), [(1.5, 1.2, False), (0.8, 8.0, False),
                                                                (1.5, 4.0, True)])
def test_localisation_is_lost_only_over_1_m_and_over_3_percent_of_the_distance(pos_std_m, pos_std_pct, stops):
    """A long traverse at 1.2 % of 125 m (1.5 m) is not lost; 1.5 m after 37 m (4 %) is."""
    h = harness()
    run_nominal(h, 10, loc={"pos_std_m": pos_std_m, "pos_std_pct": pos_std_pct})
    assert bool(h.outputs("stops")) is stops
    if stops:
        assert "localisation_stop" in h.outputs("stops")[0].reason


def test_stop_waits_for_ground_then_clear_by_command():
    h = harness()
    run_nominal(h, 3, guidance={"tilt_deg": 40.0})
    run_nominal(h, 10)
    assert h.last("response").response == "stop"
    assert h.command("CLEAR", name="no_such").status == "VALIDATION_ERROR"
    send_nominal(h)
    response = h.command("CLEAR", name="tilt_stop")
    assert response.status == "OK" and "tilt_stop" in response.message
    assert h.last("response").response == "none" and not h.last("response").stop_requested
    cleared = h.last("detections")
    assert cleared.monitor == "tilt_stop" and cleared.active is False and "ground" in cleared.cause
    assert h.events("fdir_clear")[0].args["by"] == "ground"
    assert h.command("CLEAR", name="tilt_stop").status == "VALIDATION_ERROR"


def test_camera_failure_degrades_to_optical_flow_navigation_within_two_frames_and_clears_itself():
    h = harness()
    run_nominal(h, 3)
    send_nominal(h, camera={"left_ok": False})
    h.step()
    assert h.last("response").response == "none"
    send_nominal(h, camera={"left_ok": False})
    h.step()
    status = h.last("response")
    assert status.response == "degrade" and status.navigation == "of_only" and not status.stop_requested
    assert h.outputs("stops") == []
    assert h.last("detections").fault_kind == "stereo_camera_failure"
    run_nominal(h, 9)
    assert h.last("response").response == "degrade"
    run_nominal(h, 1)
    assert h.last("response").response == "none" and h.last("response").navigation == "stereo"
    assert h.last("detections").active is False and h.events("fdir_clear")[0].args["by"] == "condition"


def test_camera_monitor_silence_counts_as_camera_failure():
    h = harness()
    silent = {k: v for k, v in NOMINAL.items() if k != "camera"}
    for _ in range(12):
        for component, values in silent.items():
            h.send("telemetry", TelemetryFrame(component=component, values=values))
        h.step()
    assert h.last("response").response == "degrade"
    assert "STALE" in h.last("detections").cause


def test_most_severe_wins_and_deescalates_when_it_clears():
    h = harness()
    run_nominal(h, 2, camera={"left_ok": False})
    run_nominal(h, 2, camera={"left_ok": False}, guidance={"tilt_deg": 30.0})
    assert h.last("response").response == "stop" and h.last("response").navigation == "of_only"
    assert {a.actionpoint for a in h.last("response").active} == {"stereo_camera_degrade", "tilt_stop"}
    send_nominal(h, camera={"left_ok": False})
    assert h.command("CLEAR", name="stop").status == "OK"
    assert h.last("response").response == "degrade"
    assert h.events("fdir_deescalate")[-1].args["response"] == "degrade"


def test_set_state_passive_reports_without_stopping_and_reset_stats():
    h = harness()
    run_nominal(h, 1)
    assert h.command("SET_STATE", actionpoint="tilt_stop", state="passive").status == "OK"
    run_nominal(h, 3, guidance={"tilt_deg": 30.0})
    assert h.outputs("stops") == [] and h.last("response").response == "none"
    detection = h.last("detections")
    assert detection.monitor == "tilt_stop" and detection.response == "none" and "passive" in detection.cause
    assert h.telemetry("trips")[-1] == 1
    stats = json.loads(h.command("GET_STATS").message)
    assert stats["actionpoints"]["tilt_stop"] == {"state": "PASSIVE", "evaluations": 5, "trips": 1,
                                                  "last_result": "TRUE"}
    assert h.command("RESET_STATS").status == "OK"
    assert h.telemetry("trips")[-1] == 0
    assert h.command("SET_STATE", actionpoint="tilt_stop", state="asleep").status == "VALIDATION_ERROR"
    assert h.command("SET_STATE", actionpoint="nope", state="active").status == "VALIDATION_ERROR"


def test_parameters_override_limits_and_initial_states():
    h = harness(limits={"max_tilt_deg": 35.0}, states={"can_stop": "disabled"})
    run_nominal(h, 4, guidance={"tilt_deg": 31.0}, can={"bus_ok": False})
    assert h.outputs("detections") == []


def health(t_ns: int, steps: int, name: str = "logger") -> HealthReport:
    return HealthReport(components=[ComponentHealth(name=name, group="nav", state="OK", steps=steps,
                                                    last_step_ns=0, failures=0, restarts=0, overruns=0)],
                        group_overruns={"nav": 0})


def test_component_whose_steps_stop_advancing_trips_warn_then_fatal():
    h = harness()
    levels = []
    for steps in [10, 20, 20, 20, 20, 20, 20, 20]:
        send_nominal(h)
        h.send("health", health(now_ns(h), steps))
        h.step()
        levels.append(h.last("response").response)
    assert levels == ["none"] * 4 + ["warn"] * 3 + ["stop"]
    assert h.events("health_heartbeat_warn")[0].severity == "WARNING_HI"
    assert h.events("health_heartbeat_fatal")[0].severity == "FATAL"
    assert [d.monitor for d in h.outputs("detections")] == ["health_heartbeat_warn", "health_heartbeat_fatal"]
    assert "logger" in h.last("stops").reason


def test_hold_then_act_from_a_table_file(tmp_path: Path):
    table = tmp_path / "hold.toml"
    table.write_text("""
[health]
enabled = false
[[watchpoints]]
name = "stalled"
channel = "can.stalled_wheels"
op = ">"
threshold = 0
[[actionpoints]]
name = "stall"
expression = "stalled"
fault_kind = "motor_stall"
response = "safe_mode"
hold_s = 0.3
""")
    h = harness(table=str(table))
    h.send("telemetry", TelemetryFrame(component="can", values={"stalled_wheels": 2}))
    h.step()
    assert h.last("response").response == "hold"
    h.step(2)
    assert h.last("response").response == "hold"
    h.step()
    assert h.last("response").response == "safe_mode"
    assert [s.reason.split(" ")[0] for s in h.outputs("stops")] == ["hold", "safe_mode"]
    assert h.events("fdir_act")[0].args["previous"] == "hold"


def test_bad_table_parameter_is_refused_with_the_entry_named(tmp_path: Path):
    table = tmp_path / "bad.toml"
    table.write_text('[[watchpoints]]\nname = "w"\nchannel = "a.b"\nop = "~"\nthreshold = 1\n')
    with pytest.raises(ValueError, match=r"bad.toml: watchpoints\[0\] \('w'\): comparison '~'"):
        harness(table=str(table))


# -- in a real schedule: publisher and FDIR in the same rate group ---------------------------------------

class TiltSource(Component):
    """Publishes guidance.tilt_deg; from t >= 0.5 s the rover is tilted; it crashes at t >= 1.0 s."""

    rate_group = "ctrl"
    tilt_deg = Telemetry(float)

    def step(self, ctx: StepContext) -> None:
        if ctx.t >= 1.0 - 1e-9:
            raise RuntimeError("guidance died")
        ctx.tlm(self.tilt_deg, 30.0 if ctx.t >= 0.5 - 1e-9 else 1.0)


def test_in_a_scheduler_fdir_answers_within_the_tick_and_sees_failures_at_once(tmp_path: Path):
    table = tmp_path / "t.toml"
    table.write_text("""
[health]
critical = ["guidance"]
[[watchpoints]]
name = "tilt_high"
channel = "guidance.tilt_deg"
op = ">"
threshold = 25.0
[[actionpoints]]
name = "tilt_stop"
expression = "tilt_high"
fault_kind = "excessive_tilt"
response = "stop"
""")
    bus = InProcessBus()
    seen: list[tuple[str, object]] = []
    bus.tap(lambda topic, msg: seen.append((topic, msg)))
    sched = Scheduler(bus, base_rate_hz=10, groups=[RateGroupSpec("ctrl", 10)], clock=SimClock())
    sched.add(TiltSource("guidance", TiltSource.params_type()), restart=RestartPolicy(mode="never"))
    fdir = FdirManager("fdir", FdirManager.params_type(table=str(table)))
    sched.add(fdir, inputs={"telemetry": ["/tlm/guidance"], "health": ["/fsw/health"],
                            "events": ["/fsw/events"]})
    sched.run(2.0)
    stops = [m for t, m in seen if t == "/fsw/stops"]
    assert [s.header.stamp_ns for s in stops] == [500_000_000, 1_000_000_000]
    assert "tilt_stop" in stops[0].reason and "health_critical_failed" in stops[1].reason
    assert "safe_mode" in stops[1].reason and "guidance" in stops[1].reason


def test_fdir_imports_only_fsw_and_libraries():
    forbidden = ("components", "bus", "hil_sim")
    for path in Path(__file__).resolve().parents[2].joinpath("fdir").glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for mod in mods:
                assert mod.split(".")[0] not in forbidden, f"{path.name} imports {mod}"

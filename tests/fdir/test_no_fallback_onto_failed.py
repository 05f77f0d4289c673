"""Navigation never falls back onto a component that is itself failed or hung: FDIR checks the sources of
the navigation it would switch to against the framework's typed health report, keeps a healthy one or
safe-stops with the failed component named; and a whole run with a hang of `of` never navigates `of_only`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from fdir import config
from fdir.component import FdirManager
from fdir.engine import NAVIGATION_FALLBACK, NAVIGATION_LOST, FdirEngine, choose_navigation
from fdir.health import HealthConfig, HealthMonitor
from fsw.cli import main
from fsw.messages import Header
from fsw.msgs.core import ComponentHealth, HealthReport, TelemetryFrame
from fsw.testing import ComponentHarness
from hil_sim.scenario import resolve

NOMINAL = {
    "guidance": {"tilt_deg": 3.0, "cross_track_m": 0.1},
    "loc": {"slip": 0.05, "pos_std_m": 0.2, "pos_std_pct": 1.0, "nis": 2.0, "imu_age_s": 0.01},
    "safeguard": {"ttc_s": math.inf},
    "camera": {"left_ok": True, "right_ok": True, "left_frozen": False, "right_frozen": False},
    "can": {"bus_ok": True, "rx_age_s": 0.01, "stalled_wheels": 0},
}
NAV_COMPONENTS = ("of", "vo", "stereo")


class Fleet:
    """Health reports for the navigation components: each steps once per report unless hung, FAILED or
    overrunning."""

    def __init__(self) -> None:
        self.steps = dict.fromkeys(NAV_COMPONENTS, 0)
        self.overruns = dict.fromkeys(NAV_COMPONENTS, 0)
        self.state = dict.fromkeys(NAV_COMPONENTS, "OK")
        self.hung: set[str] = set()
        self.overrunning: set[str] = set()
        self.group_overruns = 0

    def report(self, t_ns: int) -> HealthReport:
        for name in NAV_COMPONENTS:
            if name not in self.hung and self.state[name] == "OK":
                self.steps[name] += 10
            if name in self.overrunning:
                self.overruns[name] += 10
                self.group_overruns += 10
        comps = [ComponentHealth(name=n, group="ctrl", state=self.state[n], steps=self.steps[n], last_step_ns=0,
                                 failures=int(self.state[n] == "FAILED"), restarts=0, overruns=self.overruns[n])
                 for n in NAV_COMPONENTS]
        return HealthReport(header=Header(stamp_ns=t_ns, source="fsw"), components=comps,
                            group_overruns={"ctrl": self.group_overruns})


def harness() -> ComponentHarness:
    return ComponentHarness(FdirManager, rate_hz=10, name="fdir")


def run(h: ComponentHarness, fleet: Fleet, seconds: int, **changes: dict) -> None:
    """`seconds` of nominal telemetry (with `changes`) at 10 Hz, one health report per second."""
    for tick in range(seconds * 10):
        for component, values in NOMINAL.items():
            h.send("telemetry", TelemetryFrame(component=component, values={**values, **changes.get(component, {})}))
        if tick % 10 == 9:
            h.send("health", fleet.report(h.scheduler.tick * h.scheduler.base_period_ns))
        h.step()


def navigations(h: ComponentHarness) -> set[str]:
    return {r.navigation for r in h.outputs("response")}


def test_a_hung_of_overrunning_its_group_keeps_stereo_navigation_with_a_warning():
    h = harness()
    fleet = Fleet()
    run(h, fleet, 2)
    fleet.hung.add("of")
    fleet.overrunning.add("of")
    run(h, fleet, 4)
    last = h.last("response")
    assert any(a.fault_kind == "rate_group_overrun" and a.target == "degrade" for a in last.active)
    assert navigations(h) == {"stereo"} and not last.stop_requested
    fallback = [d for d in h.outputs("detections") if d.monitor == NAVIGATION_FALLBACK]
    assert fallback and "'of'" in fallback[0].cause and "navigation stereo instead" in fallback[0].cause


def test_camera_failure_with_of_failed_is_a_safe_stop_naming_of_and_never_of_only():
    h = harness()
    fleet = Fleet()
    run(h, fleet, 2)
    fleet.state["of"] = "FAILED"
    run(h, fleet, 2)
    run(h, fleet, 2, camera={"right_ok": False})
    last = h.last("response")
    assert navigations(h) == {"stereo"}
    assert last.stop_requested and last.actionpoint == NAVIGATION_LOST
    stop = h.last("stops")
    assert stop.kind == "navigation_source_failed" and "'of' is FAILED" in stop.reason
    assert "stereo ruled out by stereo_camera_degrade" in stop.reason
    fleet.state["of"] = "OK"                                          # restarted: of_only is safe again
    run(h, fleet, 2, camera={"right_ok": False})
    last = h.last("response")
    assert last.navigation == "of_only" and not last.stop_requested
    assert [d.active for d in h.outputs("detections") if d.monitor == NAVIGATION_LOST] == [True, False]


def test_camera_failure_with_healthy_of_still_degrades_to_of_only():
    h = harness()
    fleet = Fleet()
    run(h, fleet, 2)
    run(h, fleet, 1, camera={"left_ok": False})
    last = h.last("response")
    assert last.navigation == "of_only" and last.response == "degrade"
    assert not [d for d in h.outputs("detections") if d.monitor in (NAVIGATION_FALLBACK, NAVIGATION_LOST)]


def test_stereo_navigation_whose_vo_hangs_is_a_safe_stop_and_resumes_when_vo_steps_again():
    engine = FdirEngine(config.load("default"), self_name="fdir")
    fleet = Fleet()

    def second(t: int) -> list:
        for component, values in NOMINAL.items():
            engine.take_frame(component, values, float(t))
        engine.take_health(fleet.report(t * 10**9))
        return engine.evaluate(float(t))

    for t in range(3):
        second(t)
    assert engine.navigation == "stereo" and not engine.responses.active
    fleet.hung.add("vo")
    decisions = second(3)
    assert engine.responses.is_active(NAVIGATION_LOST)
    assert engine.responses.active[NAVIGATION_LOST].effective.stops_rover
    assert any("'vo' has not stepped" in d.cause for d in decisions)
    fleet.hung.clear()
    second(4)
    assert not engine.responses.is_active(NAVIGATION_LOST) and engine.navigation == "stereo"


@pytest.mark.parametrize(("wanted", "bad", "ruled_out", "navigation", "lost"), [
    ("of_only", {"of"}, "", "stereo", False),
    ("of_only", {"of"}, "stereo ruled out by x", "stereo", True),
    ("of_only", {"vo"}, "", "stereo", True),
    ("stereo", {"stereo"}, "", "of_only", False),
    ("stereo", set(), "", "stereo", False),
    ("of_only", set(), "stereo ruled out by x", "of_only", False),
])
def test_choose_navigation_never_picks_a_source_with_an_unusable_component(wanted, bad, ruled_out, navigation,
                                                                           lost):
    choice = choose_navigation(wanted, ruled_out, lambda name: f"'{name}' is FAILED" if name in bad else "")
    assert choice.navigation == navigation and bool(choice.lost) == lost
    assert all(f"'{name}'" in choice.lost + choice.fallback for name in bad)


def test_a_run_with_a_hang_of_of_never_navigates_of_only(tmp_path: Path):
    base = resolve("default").read_text()
    text = base.split("[[faults]]")[0].replace('name = "default"', 'name = "of_hang"')
    text = text.replace('deployment = "sil"', 'deployment = "sil_test"')  # faults need a test deployment
    text += '[[faults]]\nid = "of-hang"\nkind = "component_hang"\ntarget = "of"\nstart_s = 2.0\n'
    scenario = tmp_path / "of_hang.toml"
    scenario.write_text(text)
    out = tmp_path / "run"
    main(["run", "--scenario", str(scenario), "--out", str(out), "--duration", "7", "--no-progress"])
    summary = json.loads((out / "summary.json").read_text())
    assert [m["navigation"] for m in summary["mode_timeline"]] == ["stereo"]
    monitors = {d["monitor"]: d for d in summary["detections"]}
    stops = [s for s in summary["stops"] if s.get("kind") == "navigation_source_failed"]
    assert NAVIGATION_FALLBACK in monitors or stops
    if NAVIGATION_FALLBACK in monitors:
        assert "'of'" in monitors[NAVIGATION_FALLBACK]["cause"]


def test_a_failure_whose_event_was_lost_is_seen_in_the_typed_report():
    monitor = HealthMonitor(HealthConfig())
    fleet = Fleet()
    monitor.take_report(fleet.report(0))
    crashed_and_restarted = fleet.report(10**9)
    comps = [ComponentHealth(name=c.name, group=c.group, state=c.state, steps=c.steps, last_step_ns=0,
                             failures=2 if c.name == "of" else 0, restarts=c.restarts, overruns=c.overruns)
             for c in crashed_and_restarted.components]
    _, notices = monitor.take_report(HealthReport(header=crashed_and_restarted.header, components=comps,
                                                  group_overruns={}))
    assert [(n.kind, n.component) for n in notices] == [("failed", "of")]
    assert "failed 2 time(s) since the previous health report" in notices[0].text


def test_with_the_tables_health_checks_disabled_of_only_is_still_refused_onto_a_failed_of(tmp_path: Path):
    text = (Path(config.__file__).parent / "tables" / "default.toml").read_text()
    table = tmp_path / "no_health.toml"
    table.write_text(text.replace("[health]\n", "[health]\nenabled = false\n", 1))
    engine = FdirEngine(config.load(str(table)), self_name="fdir")
    assert engine.health is None
    fleet = Fleet()
    fleet.state["of"] = "FAILED"
    for t in range(3):
        for component, values in NOMINAL.items():
            engine.take_frame(component, {**values, **({"right_ok": False} if component == "camera" else {})},
                              float(t))
        engine.take_health(fleet.report(t * 10**9))
        engine.evaluate(float(t))
    assert engine.navigation == "stereo" and engine.responses.is_active(NAVIGATION_LOST)
    assert "'of' is FAILED" in engine.responses.active[NAVIGATION_LOST].cause

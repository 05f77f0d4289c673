"""Rate groups, fixed order, overruns (modelled in sim time), exception isolation and restart policy."""

from __future__ import annotations

import pytest

from bus.inprocess import InProcessBus
from fsw.clock import SimClock
from fsw.component import Component
from fsw.context import StepContext
from fsw.msgs.core import ComponentFault, Event, HealthReport
from fsw.params import NoParams
from fsw.scheduler import FAULT_PORT_TOPIC, HEALTH_TOPIC, RateGroupSpec, RestartPolicy, Scheduler

GROUPS = [RateGroupSpec("r100", 100), RateGroupSpec("r50", 50), RateGroupSpec("r10", 10), RateGroupSpec("r2", 2)]


class Recorder(Component):
    """Appends (name, tick, time, dt) to a shared log."""

    log: list[tuple[str, int, int, float]] = []

    def step(self, ctx: StepContext) -> None:
        self.log.append((self.name, ctx.tick, ctx.time_ns, ctx.dt))


class Exploding(Component):
    def __init__(self, name: str, params: NoParams) -> None:
        super().__init__(name, params)
        self.calls = 0

    def step(self, ctx: StepContext) -> None:
        self.calls += 1
        if self.calls == 3:
            raise ZeroDivisionError("boom")


def make(**kw) -> tuple[Scheduler, InProcessBus, list]:
    bus = InProcessBus()
    seen: list = []
    bus.tap(lambda t, m: seen.append((t, m)))
    return Scheduler(bus, base_rate_hz=100, groups=GROUPS, clock=SimClock(), **kw), bus, seen


def test_rate_groups_divide_the_base_tick_and_keep_order():
    sched, _, _ = make()
    Recorder.log = []
    for name, group in [("a", "r100"), ("b", "r50"), ("c", "r10"), ("d", "r2"), ("e", "r100")]:
        sched.add(Recorder(name, NoParams()), group=group)
    sched.run(1.0)
    counts = {n: sum(1 for e in Recorder.log if e[0] == n) for n in "abcde"}
    assert counts == {"a": 100, "b": 50, "c": 10, "d": 2, "e": 100}
    tick0 = [e[0] for e in Recorder.log if e[1] == 0]
    assert tick0 == ["a", "e", "b", "c", "d"]
    c_times = [e[2] for e in Recorder.log if e[0] == "c"]
    assert c_times == [i * 100_000_000 for i in range(10)]
    assert all(abs(e[3] - 0.1) < 1e-12 for e in Recorder.log if e[0] == "c")


def test_group_rate_must_divide_base_rate():
    with pytest.raises(ValueError, match="does not divide"):
        Scheduler(InProcessBus(), base_rate_hz=100, groups=[RateGroupSpec("odd", 30)])


def test_injected_hang_is_an_overrun_event_and_counter():
    sched, bus, seen = make(allow_fault_injection=True)
    sched.add(Recorder("nav", NoParams()), group="r50")
    sched.run(0.5)
    assert sched.total_overruns == 0
    bus.publish(FAULT_PORT_TOPIC, ComponentFault(component="nav", kind="hang"))
    sched.run(0.1)
    assert sched.groups["r50"].overruns == 5
    overruns = [m for t, m in seen if isinstance(m, Event) and m.event_id == "rate_group_overrun"]
    assert overruns and "r50" in overruns[0].message and "nav" in overruns[0].message
    bus.publish(FAULT_PORT_TOPIC, ComponentFault(component="nav", kind="clear"))
    sched.run(0.5)
    assert sched.groups["r50"].overruns == 5


def test_fault_port_is_closed_unless_allowed():
    sched, bus, _ = make()
    sched.add(Recorder("nav", NoParams()), group="r50")
    bus.publish(FAULT_PORT_TOPIC, ComponentFault(component="nav", kind="crash"))
    sched.run(0.1)
    assert sched.runners["nav"].failures == 0


def test_exception_is_isolated_and_component_restarted_up_to_limit():
    sched, _, seen = make()
    sched.add(Recorder("other", NoParams()), group="r10")
    made: list[Exploding] = []

    def factory(params: NoParams | None = None) -> Exploding:
        made.append(Exploding("bad", params or NoParams()))
        return made[-1]

    sched.add(factory(), group="r10", restart=RestartPolicy("on_failure", max_restarts=2, delay_s=0.5),
              factory=factory)
    Recorder.log = []
    sched.run(10.0)
    runner = sched.runners["bad"]
    assert runner.failures == 3 and runner.restarts == 2 and str(runner.state) == "FAILED"
    assert "ZeroDivisionError: boom" in runner.last_error
    assert sum(1 for e in Recorder.log if e[0] == "other") == 100
    fatal = [m for t, m in seen if isinstance(m, Event) and m.event_id == "component_failed"]
    assert len(fatal) == 3 and fatal[0].severity == "FATAL"
    health = [m for t, m in seen if t == HEALTH_TOPIC and isinstance(m, HealthReport)]
    assert health[-1].components[1].state == "FAILED"


def test_sim_clock_run_is_deterministic():
    def run() -> list:
        sched, _, _ = make(seed=3)
        Recorder.log = []
        sched.add(Recorder("x", NoParams()), group="r10")
        sched.run(1.0)
        return list(Recorder.log)

    assert run() == run()


@pytest.mark.parametrize(
    ("mode", "limit", "delay", "expected"),
    [("sometimes", 1, 1.0, "'never' or 'on_failure', got 'sometimes'"),
     ("on_failure", -2, 1.0, "max_restarts) must be >= 0, got -2"),
     ("on_failure", 1, -0.5, "delay_s) must be >= 0, got -0.5"),
     ("on_failure", 1, float("nan"), "delay_s) must be >= 0, got nan")],
)
def test_bad_restart_policy_is_refused_with_its_value(mode: str, limit: int, delay: float, expected: str) -> None:
    with pytest.raises(ValueError) as err:
        RestartPolicy(mode, limit, delay)
    assert expected in str(err.value)

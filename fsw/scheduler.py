"""Rate-group scheduler: a base tick divided into rate groups, as F Prime's RateGroupDriver does.

Every base tick, each group whose divider divides the tick index runs its components in their fixed
order; groups run in the order they were declared. Each component's execution time is measured (mean,
max) and a group that does not finish before its next tick is an overrun: an event and a counter.

With the simulated clock an overrun is judged on *modelled* cost (zero, unless a fault injected on
the test port makes a step hang or run slow), so runs stay bit-for-bit deterministic; with the
real-time clock it is judged on measured wall time. Exceptions in a component are isolated: the
component is marked FAILED, the others run on, and it is restarted by its policy up to a limit.

Restarts are warm: after every step that completed, the framework keeps the component's `snapshot()`,
and the new instance is `restore()`d from it, so a stateful component (the localiser) resumes from its
last good state, neither from the in-memory state that failed nor from scratch. A restored state that
fails again before one good step is dropped, and the next restart is from scratch (`fsw.RESTART`, the
ground's command, always is).

The framework watches every component's step progress, as F Prime's Health component pings its tasks:
a step that does not return (the test port's `hang`) is late after `hang_warn_cycles` of its cycles
(WARNING_HI `component_late`) and hung after `hang_fatal_cycles` (FATAL `component_hung`): it is then
FAILED like a crash, and restarted by its policy. Who watches FDIR: a *critical* component (FDIR's type
is; a deployment marks others) that is hung, or FAILED with no restart left, puts the rover in a safe
stop: `StopCommanded` (kind `framework_safe_stop`) on `/fsw/stops`, a FATAL `safe_stop` event, and the
components that publish motion commands (`/vehicle/locomotion_cmd`) are INHIBITED (no longer stepped)
until the ground ENABLEs them, so locomotion commands stop and the motor controllers' command watchdog
stops the wheels.

Commands are verified as they arrive when a `CommandGate` is installed (`use_command_gate`, as a bus tap):
a forged command never takes queue room, so a flood cannot push out a valid one, which runs within one
control cycle. Refused ones are answered UNAUTHORISED (as many as the gate keeps answers for) and reported
as events within the authenticator's budget; every admitted command's outcome is recorded unthrottled
with who sent it (session, key fingerprint, sequence). The authenticator's counters are published every
health period on `/tlm/fsw.security`. Fault injection (the test port and `fsw.INJECT_FAULT`) is honoured
only when the deployment allows it (a test deployment); otherwise it is refused and logged, naming who
asked.
"""

from __future__ import annotations

import enum
import time
import traceback
import zlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Annotated, Any

import msgspec
import numpy as np

from fsw.clock import Clock, SimClock
from fsw.component import CommandBusy, CommandRefused, CommandSpec, Component, NoArgs
from fsw.context import InputBinding, StepContext
from fsw.events import EventThrottle
from fsw.messages import Header
from fsw.msgs.core import (
    Command,
    CommandResponse,
    CommandStatus,
    ComponentFault,
    ComponentHealth,
    GroupTiming,
    HealthReport,
    Severity,
    TelemetryFrame,
)
from fsw.msgs.foxglove import Time
from fsw.msgs.mission import StopCommanded
from fsw.params import NoParams, ParameterError, Params, update_params

if TYPE_CHECKING:
    from bus.base import Bus
    from fsw.security import Admission, CommandGate

COMMAND_TOPIC = "/cmd"
RESPONSE_TOPIC = "/cmd/response"
HEALTH_TOPIC = "/fsw/health"
TIMING_TOPIC = "/fsw/timing"
FAULT_PORT_TOPIC = "/sim/component_faults"
STOPS_TOPIC = "/fsw/stops"
SECURITY_TELEMETRY = "fsw.security"
SECURITY_TOPIC = f"/tlm/{SECURITY_TELEMETRY}"
"""The command authenticator's counters (SecurityStats.as_telemetry), one TelemetryFrame per health period."""
MOTION_TOPICS = ("/vehicle/locomotion_cmd",)
"""Topics of motion commands: their publishers are inhibited by a framework safe stop."""
SAFE_STOP_KIND = "framework_safe_stop"
"""`StopCommanded.kind` of a safe stop the framework commands because a critical component was lost."""
FRAMEWORK = "fsw"
MAX_ECHO = 128
"""Longest piece of a refused command echoed in its response or event (a forgery may carry megabytes)."""

CommandFilter = Callable[[Command], tuple[bool, str]]
Intake = Callable[[], None]
"""Called at the start of every tick, before commands are taken (e.g. the local console bridge's inbox)."""


class ComponentState(enum.StrEnum):
    OK = "OK"
    FAILED = "FAILED"
    DISABLED = "DISABLED"
    INHIBITED = "INHIBITED"
    """Not stepped because the framework put the rover in a safe stop (it commands motion)."""


class InjectedCrash(RuntimeError):
    """Raised in place of a component's step when a crash is injected on the test port."""


@dataclass(frozen=True)
class RestartPolicy:
    """What to do when a component fails: never restart, or restart after a delay, up to a limit; and,
    if it is `critical` (None: as its type says), safe-stop the rover once it is hung or FAILED for good."""

    mode: str = "on_failure"
    max_restarts: int = 3
    delay_s: float = 1.0
    critical: bool | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("never", "on_failure"):
            raise ValueError(f"restart mode must be 'never' or 'on_failure', got {self.mode!r}")
        if self.max_restarts < 0:
            raise ValueError(f"restart limit (max_restarts) must be >= 0, got {self.max_restarts}")
        if not self.delay_s >= 0:
            raise ValueError(f"restart delay (delay_s) must be >= 0, got {self.delay_s}")


@dataclass(frozen=True)
class RateGroupSpec:
    name: str
    rate_hz: float


@dataclass
class _Stats:
    """Execution statistics over the current reporting window and the whole run."""

    count: int = 0
    total_ns: int = 0
    max_ns: int = 0
    window_count: int = 0
    window_total_ns: int = 0
    window_max_ns: int = 0

    def add(self, ns: int) -> None:
        self.count += 1
        self.total_ns += ns
        self.max_ns = max(self.max_ns, ns)
        self.window_count += 1
        self.window_total_ns += ns
        self.window_max_ns = max(self.window_max_ns, ns)

    def window_mean_us(self) -> float:
        return self.window_total_ns / self.window_count / 1e3 if self.window_count else 0.0

    def reset_window(self) -> None:
        self.window_count = self.window_total_ns = self.window_max_ns = 0


@dataclass
class Runner:
    """One component instance in its rate group, with its context, state and statistics."""

    component: Component
    factory: Callable[[Params], Component]
    group: str
    ctx: StepContext
    policy: RestartPolicy
    state: ComponentState = ComponentState.OK
    started: bool = False
    failures: int = 0
    restarts: int = 0
    overruns: int = 0
    failed_at_ns: int = 0
    last_step_ns: int = -1
    steps: int = 0
    last_error: str = ""
    injected: ComponentFault | None = None
    critical: bool = False
    snapshot: Any = None
    """The component's last good state (`Component.snapshot()` after a completed step), or None."""
    snapshot_ns: int = -1
    resume_from: Any = None
    """The state the next setup restores (set by an automatic restart)."""
    on_probation: bool = False
    """Restored from a snapshot and no step completed since: failing now drops the snapshot."""
    stalled_cycles: int = 0
    """Consecutive cycles of its group in which its step did not return (hang detection)."""
    stats: _Stats = field(default_factory=_Stats)
    pending: deque[tuple[Command, Any, CommandSpec, Admission | None]] = field(default_factory=deque)


@dataclass
class RateGroup:
    spec: RateGroupSpec
    divider: int
    period_ns: int
    runners: list[Runner] = field(default_factory=list)
    cycles: int = 0
    overruns: int = 0
    window_cycles: int = 0
    window_overruns: int = 0
    window_max_ns: int = 0


class Scheduler:
    """Owns the loop: ticks, rate groups, component steps, commands, health and overrun detection."""

    def __init__(self, bus: Bus, *, base_rate_hz: float = 100.0, groups: list[RateGroupSpec] | None = None,
                 clock: Clock | None = None, seed: int = 0, health_period_s: float = 1.0,
                 allow_fault_injection: bool = False, throttle: EventThrottle | None = None,
                 command_filter: CommandFilter | None = None, hang_warn_cycles: int = 3,
                 hang_fatal_cycles: int = 5, motion_topics: tuple[str, ...] = MOTION_TOPICS) -> None:
        if base_rate_hz <= 0:
            raise ValueError(f"base rate must be > 0 Hz, got {base_rate_hz}")
        if not 1 <= hang_warn_cycles < hang_fatal_cycles:
            raise ValueError(f"hang detection needs 1 <= hang_warn_cycles < hang_fatal_cycles, got "
                             f"{hang_warn_cycles} and {hang_fatal_cycles}")
        self.bus = bus
        self.clock: Clock = clock or SimClock()
        self.base_rate_hz = base_rate_hz
        self.base_period_ns = round(1e9 / base_rate_hz)
        self.seed = seed
        self.tick = 0
        self.time_ns = 0
        self.throttle = throttle or EventThrottle()
        self.command_filter = command_filter
        self.allow_fault_injection = allow_fault_injection
        self.groups: dict[str, RateGroup] = {}
        self.runners: dict[str, Runner] = {}
        self.stop_reason = ""
        self.hang_warn_cycles = hang_warn_cycles
        self.hang_fatal_cycles = hang_fatal_cycles
        self.motion_topics = frozenset(motion_topics)
        self.safe_stops: list[StopCommanded] = []
        """Every safe stop the framework commanded, oldest first."""
        self.motion_inhibited: set[str] = set()
        self.lost_critical: set[str] = set()
        """Critical components whose loss safe-stopped the rover (one stop each)."""
        self._health_divider = max(1, round(health_period_s * base_rate_hz))
        self._fsw_ctx = self._make_context(FRAMEWORK, NoParams(), {}, {})
        self._cmd_sub = bus.subscribe(COMMAND_TOPIC, depth=64, policy="keep_all", name=FRAMEWORK)
        self._fault_sub = bus.subscribe(FAULT_PORT_TOPIC, depth=64, policy="keep_all", name=FRAMEWORK)
        self.command_gate: CommandGate | None = None
        self.intakes: list[Intake] = []
        self.fault_injections_refused = 0
        self._security_tick = -1
        for spec in groups or [RateGroupSpec("default", base_rate_hz)]:
            self.add_group(spec)

    # -- construction ----------------------------------------------------------------------------------

    def add_group(self, spec: RateGroupSpec) -> RateGroup:
        """Declare a rate group; its rate must divide the base rate exactly."""
        if spec.name in self.groups:
            raise ValueError(f"rate group {spec.name!r} declared twice")
        if spec.rate_hz <= 0:
            raise ValueError(f"rate group {spec.name!r}: rate must be > 0 Hz, got {spec.rate_hz}")
        divider = self.base_rate_hz / spec.rate_hz
        if abs(divider - round(divider)) > 1e-9 or round(divider) < 1:
            raise ValueError(f"rate group {spec.name!r}: {spec.rate_hz} Hz does not divide the base rate "
                             f"{self.base_rate_hz} Hz")
        group = RateGroup(spec, round(divider), round(divider) * self.base_period_ns)
        self.groups[spec.name] = group
        return group

    def add(self, component: Component, *, group: str | None = None,
            inputs: dict[str, list[str]] | None = None, outputs: dict[str, str] | None = None,
            restart: RestartPolicy | None = None,
            factory: Callable[[Params], Component] | None = None) -> Runner:
        """Add a component to a rate group, binding its input ports to topics and outputs to topics.

        `inputs` maps port name -> topics it listens to (several = fan-in); `outputs` maps port name ->
        topic (default `/<component>/<port>`, or the port's declared topic).
        """
        name = component.name
        if name in self.runners or name == FRAMEWORK:
            raise ValueError(f"component name {name!r} is already used")
        group_name = group or component.rate_group or next(iter(self.groups))
        if group_name not in self.groups:
            raise ValueError(f"component {name!r}: unknown rate group {group_name!r} "
                             f"(declared: {', '.join(self.groups)})")
        declared_in = type(component).inputs()
        declared_out = type(component).outputs()
        bindings: dict[str, InputBinding] = {}
        for port_name, topics in (inputs or {}).items():
            port = declared_in.get(port_name)
            if port is None:
                raise ValueError(f"component {name!r} has no input {port_name!r}")
            subs = [self.bus.subscribe(t, depth=port.depth, policy=str(port.overflow), name=name)
                    for t in topics]
            bindings[port_name] = InputBinding(port, subs)
        out_topics = {p: (o.topic or f"/{name}/{p}") for p, o in declared_out.items()}
        for port_name, topic in (outputs or {}).items():
            if port_name not in declared_out:
                raise ValueError(f"component {name!r} has no output {port_name!r}")
            out_topics[port_name] = topic
        ctx = self._make_context(name, component.params, out_topics, bindings)
        policy = restart or RestartPolicy()
        runner = Runner(component, factory or (lambda _params: component), group_name, ctx, policy,
                        critical=type(component).critical if policy.critical is None else policy.critical)
        self.runners[name] = runner
        self.groups[group_name].runners.append(runner)
        return runner

    def _make_context(self, name: str, params: Any, out_topics: dict[str, str],
                      bindings: dict[str, InputBinding]) -> StepContext:
        seed_seq = np.random.SeedSequence([self.seed, zlib.crc32(name.encode())])
        return StepContext(name, params, np.random.Generator(np.random.PCG64(seed_seq)), self.bus.publish,
                           self.throttle, out_topics, bindings, self.request_stop)

    # -- running ---------------------------------------------------------------------------------------

    def request_stop(self, reason: str) -> None:
        """End the run after the current tick (the simulator calls this when the mission is over)."""
        if not self.stop_reason:
            self.stop_reason = reason

    def run(self, duration_s: float | None = None, *, max_ticks: int | None = None,
            on_tick: Callable[[int], None] | None = None) -> None:
        """Run ticks until the duration elapses, `max_ticks` is reached, or a stop is requested."""
        limit = max_ticks if max_ticks is not None else (
            round(duration_s * self.base_rate_hz) if duration_s is not None else None)
        end = self.tick + limit if limit is not None else None
        while (end is None or self.tick < end) and not self.stop_reason:
            self.clock.wait_until(self.tick * self.base_period_ns)
            if self.stop_reason:
                break
            self.run_tick()
            if on_tick is not None:
                on_tick(self.tick)
        if self.tick > 0 and self._security_tick != self.tick - 1:
            self._publish_security(self.tick - 1)     # the final counts, so a run's record ends with them

    def run_tick(self) -> None:
        """One base tick: commands, then every due rate group in order, then periodic health."""
        self.time_ns = self.tick * self.base_period_ns
        tick_wall_start = time.perf_counter_ns()
        self._fsw_ctx.time_ns = self.time_ns
        for intake in self.intakes:
            intake()
        self._take_fault_injections()
        self._dispatch_commands()
        for group in self.groups.values():
            if self.tick % group.divider == 0:
                self._run_group(group, tick_wall_start)
        if self.tick % self._health_divider == self._health_divider - 1:
            self._publish_health()
            self._publish_security(self.tick)
        self.tick += 1

    def _run_group(self, group: RateGroup, tick_wall_start: int) -> None:
        modelled_cost_ns = 0
        slowest: Runner | None = None
        slowest_ns = -1
        for runner in group.runners:
            wall_ns, cost_ns = self._step(runner, group)
            modelled_cost_ns += cost_ns
            key = cost_ns if not self.clock.realtime else wall_ns
            if key > slowest_ns:
                slowest, slowest_ns = runner, key
        group_wall_ns = time.perf_counter_ns() - tick_wall_start
        group.cycles += 1
        group.window_cycles += 1
        group.window_max_ns = max(group.window_max_ns, group_wall_ns)
        elapsed = group_wall_ns if self.clock.realtime else modelled_cost_ns
        if elapsed > group.period_ns:
            group.overruns += 1
            group.window_overruns += 1
            culprit = slowest.component.name if slowest else "?"
            if slowest is not None:
                slowest.overruns += 1
            self._fsw_ctx.event(Severity.WARNING_HI, "rate_group_overrun",
                                f"rate group '{group.spec.name}' overrun: {elapsed / 1e6:.1f} ms > "
                                f"{group.period_ns / 1e6:.1f} ms period (slowest: {culprit})",
                                group=group.spec.name, elapsed_ms=elapsed / 1e6, component=culprit)

    def _step(self, runner: Runner, group: RateGroup) -> tuple[int, int]:
        """Step one component, isolating exceptions. Returns (wall ns, modelled cost ns)."""
        if runner.state in (ComponentState.DISABLED, ComponentState.INHIBITED):
            return 0, 0
        if runner.state is ComponentState.FAILED and not self._maybe_restart(runner):
            return 0, 0
        ctx = runner.ctx
        ctx.dt = ((self.time_ns - runner.last_step_ns) * 1e-9 if runner.last_step_ns >= 0
                  else group.period_ns * 1e-9)
        ctx.time_ns = self.time_ns
        ctx.tick = self.tick
        ctx.telemetry = {}
        if runner.injected is not None and runner.injected.kind == "hang":
            self._stalled(runner, group)
            return 0, self._modelled_cost(runner, group)
        start = time.perf_counter_ns()
        completed = False
        try:
            if not runner.started:
                runner.component.setup(ctx)
                runner.started = True
                self._resume(runner)
            self._execute_pending_commands(runner)
            if runner.injected is not None and runner.injected.kind == "crash":
                raise InjectedCrash(f"crash injected into {runner.component.name}")
            runner.component.step(ctx)
            self._keep_snapshot(runner)
            completed = True
        except Exception as exc:
            self._fail(runner, exc)
        if completed:
            runner.stalled_cycles = 0
            runner.on_probation = False
        wall = time.perf_counter_ns() - start
        runner.stats.add(wall)
        runner.last_step_ns = self.time_ns
        runner.steps += 1
        if ctx.telemetry:
            self.bus.publish(f"/tlm/{runner.component.name}",
                             TelemetryFrame(header=Header(seq=runner.steps, stamp_ns=self.time_ns,
                                                          source=runner.component.name),
                                            component=runner.component.name, values=ctx.telemetry))
        return wall, self._modelled_cost(runner, group)

    def _modelled_cost(self, runner: Runner, group: RateGroup) -> int:
        fault = runner.injected
        if fault is None or fault.kind not in ("hang", "slow"):
            return 0
        factor = fault.factor if fault.kind == "slow" else max(fault.factor, 10.0)
        return int(factor * group.period_ns)

    def _keep_snapshot(self, runner: Runner) -> None:
        """Keep the component's state after a completed step (its last good state)."""
        state = runner.component.snapshot()
        if state is not None:
            runner.snapshot = state
            runner.snapshot_ns = self.time_ns

    def _resume(self, runner: Runner) -> None:
        """After an automatic restart's setup: restore the new instance from the last good snapshot."""
        state, runner.resume_from = runner.resume_from, None
        if state is None:
            return
        name = runner.component.name
        try:
            runner.component.restore(state)
        except Exception as exc:
            runner.snapshot = None
            self._fsw_ctx.event(Severity.WARNING_HI, "component_restore_failed",
                                f"component '{name}' could not resume from its state at "
                                f"{runner.snapshot_ns * 1e-9:.2f} s ({type(exc).__name__}: {exc}): "
                                f"starting from scratch", component=name, error=f"{type(exc).__name__}: {exc}")
            runner.component = runner.factory(runner.ctx.params)
            runner.ctx.params = runner.component.params
            runner.component.setup(runner.ctx)
            return
        runner.on_probation = True
        self._fsw_ctx.event(Severity.ACTIVITY_HI, "component_resumed",
                            f"component '{name}' resumed from its last good state (at "
                            f"{runner.snapshot_ns * 1e-9:.2f} s)", component=name,
                            snapshot_t=runner.snapshot_ns * 1e-9)

    def _stalled(self, runner: Runner, group: RateGroup) -> None:
        """A cycle in which the component's step did not return: late, then hung (and FAILED)."""
        runner.stalled_cycles += 1
        cycles = runner.stalled_cycles
        name = runner.component.name
        seconds = cycles * group.period_ns * 1e-9
        if cycles == self.hang_warn_cycles:
            self._fsw_ctx.event(Severity.WARNING_HI, "component_late",
                                f"component '{name}' has not completed a step in {cycles} cycles "
                                f"({seconds:.2f} s)", component=name, cycles=cycles)
        if cycles < self.hang_fatal_cycles:
            return
        self._mark_failed(runner, f"hung: no step completed in {cycles} cycles ({seconds:.2f} s)", "hang",
                          "component_hung", "is hung and is isolated")

    def _fail(self, runner: Runner, exc: BaseException) -> None:
        where = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
        place = f" at {where.filename.rsplit('/', 1)[-1]}:{where.lineno}" if where else ""
        self._mark_failed(runner, f"{type(exc).__name__}: {exc}{place}", "crash", "component_failed",
                          "failed and is isolated")

    def _mark_failed(self, runner: Runner, error: str, fault: str, event_id: str, what: str) -> None:
        """FAILED (isolated until its policy restarts it), with a FATAL event naming it, the fault (crash
        or hang) and the error; a critical component that cannot come back safe-stops the rover."""
        runner.state = ComponentState.FAILED
        runner.failures += 1
        runner.failed_at_ns = self.time_ns
        runner.last_error = error
        runner.stalled_cycles = 0
        name = runner.component.name
        dropped = runner.on_probation and runner.snapshot is not None
        if runner.on_probation:
            runner.snapshot = None
            runner.on_probation = False
        note = "; the state it resumed from is dropped" if dropped else ""
        restartable = self._can_restart(runner)
        self._fsw_ctx.event_unthrottled(Severity.FATAL, event_id, f"component '{name}' {what}: {error}{note}",
                                        component=name, fault=fault, error=error, failures=runner.failures,
                                        critical=runner.critical, restartable=restartable)
        if runner.critical and (fault == "hang" or not restartable) and name not in self.lost_critical:
            self.lost_critical.add(name)
            why = "is hung" if fault == "hang" else f"failed after {runner.restarts} restarts"
            self.safe_stop(f"critical component '{name}' {why} ({error})", component=name, fault=fault)

    def _can_restart(self, runner: Runner) -> bool:
        return (runner.policy.mode != "never" and runner.restarts < runner.policy.max_restarts
                and runner.component.name not in self.motion_inhibited)

    def _maybe_restart(self, runner: Runner) -> bool:
        policy = runner.policy
        if not self._can_restart(runner):
            return False
        if self.time_ns - runner.failed_at_ns < policy.delay_s * 1e9:
            return False
        self._replace(runner, warm=True)
        runner.restarts += 1
        how = (f"from its last good state (at {runner.snapshot_ns * 1e-9:.2f} s)" if runner.resume_from is not None
               else "from scratch")
        self._fsw_ctx.event(Severity.WARNING_LO, "component_restarted",
                            f"component '{runner.component.name}' restarted {how} "
                            f"({runner.restarts}/{policy.max_restarts})",
                            component=runner.component.name, restarts=runner.restarts,
                            warm=runner.resume_from is not None)
        return True

    def _replace(self, runner: Runner, *, warm: bool) -> None:
        """A new instance in place of the old one; `warm`: it will be restored from the last snapshot."""
        runner.component = runner.factory(runner.ctx.params)
        runner.ctx.params = runner.component.params
        runner.started = False
        runner.state = ComponentState.OK
        runner.stalled_cycles = 0
        runner.on_probation = False
        runner.resume_from = runner.snapshot if warm else None

    # -- safe stop -------------------------------------------------------------------------------------

    def safe_stop(self, reason: str, *, component: str = "", fault: str = "") -> StopCommanded:
        """Stop the rover: `StopCommanded` on `/fsw/stops`, a FATAL event, and every component that
        publishes motion commands INHIBITED (not stepped until the ground ENABLEs it)."""
        inhibited = self._inhibit_motion()
        text = f"framework safe stop: {reason}"
        stop = StopCommanded(header=Header(seq=len(self.safe_stops) + 1, stamp_ns=self.time_ns, source=FRAMEWORK),
                             timestamp=Time.from_ns(self.time_ns), reason=text, source=FRAMEWORK,
                             kind=SAFE_STOP_KIND)
        self.safe_stops.append(stop)
        self.bus.publish(STOPS_TOPIC, stop)
        self._fsw_ctx.event_unthrottled(Severity.FATAL, "safe_stop",
                                        f"{text}; motion commands inhibited: {', '.join(inhibited) or 'none'}",
                                        component=component, fault=fault, kind=SAFE_STOP_KIND,
                                        inhibited=inhibited)
        return stop

    def _inhibit_motion(self) -> list[str]:
        """Inhibit every component with an output on a motion topic; returns their names."""
        names = []
        for name, runner in self.runners.items():
            if not self.motion_topics.intersection(runner.ctx.output_topics.values()):
                continue
            names.append(name)
            self.motion_inhibited.add(name)
            if runner.state is ComponentState.OK:
                runner.state = ComponentState.INHIBITED
        return names

    # -- fault injection (test port) -------------------------------------------------------------------

    def _take_fault_injections(self) -> None:
        for fault in self._fault_sub.drain():
            runner = self.runners.get(fault.component)
            if not self.allow_fault_injection:
                if runner is not None:   # a fault for a component of another part is that part's to judge
                    self._refuse_fault_injection(fault.component, fault.kind, f"test port ({fault.header.source!r})")
                continue
            if runner is None:
                self._fsw_ctx.event(Severity.WARNING_LO, "fault_unknown_component",
                                    f"fault injection for unknown component '{fault.component}' ignored")
                continue
            runner.injected = fault if fault.active and fault.kind != "clear" else None

    def _refuse_fault_injection(self, component: str, kind: str, sender: str) -> None:
        """Count and log a fault injection this deployment does not allow (it is not a test deployment)."""
        self.fault_injections_refused += 1
        self._fsw_ctx.event(Severity.WARNING_HI, "fault_injection_refused",
                            f"SECURITY: fault injection ({kind[:32]} into {component[:64]!r}) from {sender} refused: "
                            f"this deployment is not marked for testing", component=component[:64],
                            kind=kind[:32], sender=sender, refused=self.fault_injections_refused)

    # -- commands --------------------------------------------------------------------------------------

    def use_command_gate(self, gate: CommandGate) -> None:
        """Verify commands as they arrive (the gate taps the bus) instead of queueing them unverified:
        from now on each tick executes what the gate admitted and answers what it refused."""
        self.command_gate = gate
        self.bus.tap(gate.tap)
        self.bus.unsubscribe(self._cmd_sub)

    def _respond(self, cmd: Command, status: CommandStatus, message: str = "", who: Admission | None = None) -> None:
        self.bus.publish(RESPONSE_TOPIC, CommandResponse(
            header=Header(seq=cmd.cmd_seq, stamp_ns=self.time_ns, source=FRAMEWORK),
            opcode=cmd.opcode, cmd_seq=cmd.cmd_seq, status=str(status), message=message))
        if who is not None:
            self._record_executed(cmd, status, message, who)
            return
        if status is CommandStatus.UNAUTHORISED:
            self._fsw_ctx.event(Severity.WARNING_HI, "security_command_refused",
                                f"SECURITY: command {cmd.opcode!r} from session {cmd.session!r} refused: {message}",
                                opcode=cmd.opcode, session=cmd.session, reason=message)
            return
        severity = Severity.ACTIVITY_HI if status is CommandStatus.OK else Severity.WARNING_LO
        self._fsw_ctx.event(severity, f"command_{status.lower()}",
                            f"command {cmd.opcode} #{cmd.cmd_seq}: {status}" + (f" ({message})" if message else ""),
                            opcode=cmd.opcode, status=str(status))

    def _record_executed(self, cmd: Command, status: CommandStatus, message: str, who: Admission) -> None:
        """Every admitted command's outcome, unthrottled (the authenticator's rate limit bounds them), with
        who sent it: the session, its key's fingerprint and the command's sequence number."""
        severity = Severity.ACTIVITY_HI if status is CommandStatus.OK else Severity.WARNING_LO
        detail = f" ({message[:200]})" if message else ""
        self._fsw_ctx.event_unthrottled(
            severity, "command_executed",
            f"command {cmd.opcode} #{cmd.cmd_seq} from session {who.session!r} (key {who.key_fingerprint}, "
            f"seq {who.seq}): {status}{detail}", opcode=cmd.opcode, cmd_seq=cmd.cmd_seq, status=str(status),
            session=who.session, key_fingerprint=who.key_fingerprint, seq=who.seq)

    def _refuse_unauthorised(self, cmd: Command, admission: Admission) -> None:
        """Answer a command the gate refused; an event only when the admission says so (its budget)."""
        opcode = cmd.opcode[:MAX_ECHO]
        self.bus.publish(RESPONSE_TOPIC, CommandResponse(
            header=Header(seq=cmd.cmd_seq, stamp_ns=self.time_ns, source=FRAMEWORK), opcode=opcode,
            cmd_seq=cmd.cmd_seq, status=str(CommandStatus.UNAUTHORISED), message=admission.message[:MAX_ECHO]))
        if admission.log_event:
            session = admission.session[:MAX_ECHO]
            self._fsw_ctx.event_unthrottled(
                Severity.WARNING_HI, "security_command_refused",
                f"SECURITY: command {opcode!r} from session {session!r} refused: {admission.message[:MAX_ECHO]}",
                opcode=opcode, session=session, reason=admission.reason, seq=admission.seq)

    def _dispatch_commands(self) -> None:
        if self.command_gate is None:
            for cmd in self._cmd_sub.drain():
                self.dispatch(cmd)
            return
        admitted, refused = self.command_gate.take()
        for cmd, admission in admitted:
            self._route(cmd, admission)
        for cmd, admission in refused:
            self._refuse_unauthorised(cmd, admission)

    def dispatch(self, cmd: Command) -> None:
        """Validate a command now; queue it for its component's next step or run a framework command."""
        if self.command_filter is not None:
            ok, why = self.command_filter(cmd)
            if not ok:
                self._respond(cmd, CommandStatus.UNAUTHORISED, why)
                return
        self._route(cmd, None)

    def _route(self, cmd: Command, who: Admission | None) -> None:
        """An accepted command: queued for its component's next step, or a framework command run now."""
        target, _, name = cmd.opcode.partition(".")
        if target == FRAMEWORK:
            self._framework_command(cmd, name, who)
            return
        runner = self.runners.get(target)
        spec = type(runner.component).commands().get(name) if runner else None
        if runner is None or spec is None:
            self._respond(cmd, CommandStatus.INVALID_OPCODE, f"no command {cmd.opcode!r}", who)
            return
        try:
            args = msgspec.convert(cmd.args, spec.args_type, strict=False)
        except msgspec.ValidationError as exc:
            self._respond(cmd, CommandStatus.VALIDATION_ERROR, str(exc), who)
            return
        if runner.state is not ComponentState.OK:
            self._respond(cmd, CommandStatus.BUSY, f"component '{target}' is {runner.state}", who)
            return
        runner.pending.append((cmd, args, spec, who))

    def _execute_pending_commands(self, runner: Runner) -> None:
        while runner.pending:
            cmd, args, spec, who = runner.pending.popleft()
            try:
                message = spec.handler(runner.component, runner.ctx, args)
            except CommandBusy as exc:
                self._respond(cmd, CommandStatus.BUSY, str(exc), who)
            except CommandRefused as exc:
                self._respond(cmd, CommandStatus.VALIDATION_ERROR, str(exc), who)
            except Exception as exc:
                self._respond(cmd, CommandStatus.EXECUTION_ERROR, f"{type(exc).__name__}: {exc}", who)
            else:
                self._respond(cmd, CommandStatus.OK, message or "", who)

    def _framework_command(self, cmd: Command, name: str, who: Admission | None = None) -> None:
        sender = f"session {who.session!r}" if who is not None else f"session {cmd.session[:MAX_ECHO]!r} (unsigned)"

        def inject(args: FaultArgs) -> str:
            return self._cmd_inject_fault(args, sender)

        handlers: dict[str, tuple[type[msgspec.Struct], Callable[[Any], str]]] = {
            "NOOP": (NoArgs, lambda a: "no-op"),
            "SET_PARAM": (SetParamArgs, self._cmd_set_param),
            "GET_PARAMS": (ComponentArgs, self._cmd_get_params),
            "RESTART": (ComponentArgs, self._cmd_restart),
            "DISABLE": (ComponentArgs, lambda a: self._cmd_set_state(a, ComponentState.DISABLED)),
            "ENABLE": (ComponentArgs, lambda a: self._cmd_set_state(a, ComponentState.OK)),
            "INJECT_FAULT": (FaultArgs, inject),
        }
        entry = handlers.get(name)
        if entry is None:
            self._respond(cmd, CommandStatus.INVALID_OPCODE, f"no command {cmd.opcode!r}", who)
            return
        args_type, handler = entry
        try:
            args = msgspec.convert(cmd.args, args_type, strict=False)
            message = handler(args)
        except (msgspec.ValidationError, ParameterError, KeyError, CommandRefused) as exc:
            self._respond(cmd, CommandStatus.VALIDATION_ERROR, str(exc).strip("'\""), who)
            return
        self._respond(cmd, CommandStatus.OK, message, who)

    def _runner(self, name: str) -> Runner:
        runner = self.runners.get(name)
        if runner is None:
            raise KeyError(f"unknown component {name!r}")
        return runner

    def _cmd_set_param(self, args: SetParamArgs) -> str:
        """Change one parameter; it acts from the component's next step. A restart-only parameter, or a
        value the component cannot apply (`on_params_changed` raises), is refused and nothing changes."""
        runner = self._runner(args.component)
        component = runner.component
        previous = component.params
        component.params = runner.ctx.params = update_params(args.component, previous, args.name, args.value)
        try:
            component.on_params_changed(runner.ctx)
        except Exception as exc:
            component.params = runner.ctx.params = previous
            outcome = "not changed"
            try:
                component.on_params_changed(runner.ctx)
            except Exception as restore_exc:
                self._fail(runner, restore_exc)
                outcome = "restoring the previous value failed too: component FAILED"
            raise ParameterError(args.component, args.name, f"value {args.value!r} refused by the component "
                                 f"({type(exc).__name__}: {exc}); {outcome}") from exc
        return f"{args.component}.{args.name} = {args.value!r} (acts from the next step)"

    def _cmd_get_params(self, args: ComponentArgs) -> str:
        runner = self._runner(args.component)
        return msgspec.json.encode(runner.component.params).decode()

    def restart_component(self, name: str, *, warm: bool) -> None:
        """Replace a component by a new instance now (its setup runs at its next step); `warm`: restored
        from its last good snapshot, else from scratch (and the snapshot is forgotten)."""
        runner = self._runner(name)
        self._replace(runner, warm=warm)
        if not warm:
            runner.snapshot = None
        self.motion_inhibited.discard(name)

    def _cmd_restart(self, args: ComponentArgs) -> str:
        self.restart_component(args.component, warm=False)
        return f"{args.component} restarted by command (from scratch)"

    def _cmd_inject_fault(self, args: FaultArgs, sender: str) -> str:
        """Live fault injection (PX4's `failure`): as the test port, only in a test deployment."""
        if not self.allow_fault_injection:
            self._refuse_fault_injection(args.component, args.kind, sender)
            raise CommandRefused("fault injection is refused: this deployment is not marked for testing "
                                 "(scheduler.test_deployment)")
        runner = self._runner(args.component)
        runner.injected = (None if args.kind == "clear" else
                           ComponentFault(header=Header(stamp_ns=self.time_ns, source=FRAMEWORK),
                                          component=args.component, kind=args.kind, factor=args.factor))
        return f"fault {args.kind} injected into {args.component}" if args.kind != "clear" else \
            f"faults of {args.component} cleared"

    def _cmd_set_state(self, args: ComponentArgs, state: ComponentState) -> str:
        runner = self._runner(args.component)
        runner.state = state
        if state is ComponentState.OK:
            self.motion_inhibited.discard(args.component)
        return f"{args.component} {state}"

    # -- health ----------------------------------------------------------------------------------------

    def _publish_health(self) -> None:
        components = [ComponentHealth(
            name=r.component.name, group=r.group, state=str(r.state), steps=r.steps,
            last_step_ns=r.last_step_ns, failures=r.failures, restarts=r.restarts,
            overruns=r.overruns) for r in self.runners.values()]
        header = Header(seq=self.tick, stamp_ns=self.time_ns, source=FRAMEWORK)
        self.bus.publish(HEALTH_TOPIC, HealthReport(
            header=header, components=components,
            group_overruns={g.spec.name: g.overruns for g in self.groups.values()}))
        for group in self.groups.values():
            self.bus.publish(TIMING_TOPIC, GroupTiming(
                header=header, group=group.spec.name, cycles=group.window_cycles,
                overruns=group.window_overruns,
                exec_mean_us={r.component.name: round(r.stats.window_mean_us(), 2) for r in group.runners},
                exec_max_us={r.component.name: round(r.stats.window_max_ns / 1e3, 2) for r in group.runners},
                group_max_us=round(group.window_max_ns / 1e3, 2)))
            group.window_cycles = group.window_overruns = group.window_max_ns = 0
            for r in group.runners:
                r.stats.reset_window()

    def _publish_security(self, tick: int) -> None:
        """The authenticator's counters (and refused fault injections) as a TelemetryFrame, stamped `tick`."""
        gate = self.command_gate
        if gate is None:
            return
        self._security_tick = tick
        values: dict[str, float | int | bool | str] = dict(gate.auth.stats().as_telemetry())
        values["fault_injections_refused"] = self.fault_injections_refused
        self.bus.publish(SECURITY_TOPIC, TelemetryFrame(
            header=Header(seq=tick, stamp_ns=self.time_ns, source=FRAMEWORK), component=SECURITY_TELEMETRY,
            values=values))

    @property
    def total_overruns(self) -> int:
        return sum(g.overruns for g in self.groups.values())


class SetParamArgs(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    component: str
    name: str
    value: Any


class ComponentArgs(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    component: str


class FaultArgs(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """`fsw.INJECT_FAULT`: what the test port carries (crash, hang, slow by `factor`, clear)."""

    component: str
    kind: Annotated[str, msgspec.Meta(pattern="^(crash|hang|slow|clear)$")]
    factor: Annotated[float, msgspec.Meta(ge=1.0, le=100.0)] = 2.0


"""Rate-group scheduler: a base tick divided into rate groups, as F Prime's RateGroupDriver does.

Every base tick, each group whose divider divides the tick index runs its components in their fixed
order; groups run in the order they were declared. Each component's execution time is measured (mean,
max) and a group that does not finish before its next tick is an overrun: an event and a counter.

With the simulated clock an overrun is judged on *modelled* cost (zero, unless a fault injected on
the test port makes a step hang or run slow), so runs stay bit-for-bit deterministic; with the
real-time clock it is judged on measured wall time. Exceptions in a component are isolated: the
component is marked FAILED, the others run on, and it is restarted by its policy up to a limit.
"""

from __future__ import annotations

import enum
import time
import traceback
import zlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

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
from fsw.params import NoParams, ParameterError, update_params

if TYPE_CHECKING:
    from bus.base import Bus

COMMAND_TOPIC = "/cmd"
RESPONSE_TOPIC = "/cmd/response"
HEALTH_TOPIC = "/fsw/health"
TIMING_TOPIC = "/fsw/timing"
FAULT_PORT_TOPIC = "/sim/component_faults"
FRAMEWORK = "fsw"

CommandFilter = Callable[[Command], tuple[bool, str]]


class ComponentState(enum.StrEnum):
    OK = "OK"
    FAILED = "FAILED"
    DISABLED = "DISABLED"


class InjectedCrash(RuntimeError):
    """Raised in place of a component's step when a crash is injected on the test port."""


@dataclass(frozen=True)
class RestartPolicy:
    """What to do when a component raises: never restart, or restart after a delay, up to a limit."""

    mode: str = "on_failure"
    max_restarts: int = 3
    delay_s: float = 1.0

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
    factory: Callable[[], Component]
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
    stats: _Stats = field(default_factory=_Stats)
    pending: deque[tuple[Command, Any, CommandSpec]] = field(default_factory=deque)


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
                 command_filter: CommandFilter | None = None) -> None:
        if base_rate_hz <= 0:
            raise ValueError(f"base rate must be > 0 Hz, got {base_rate_hz}")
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
        self._health_divider = max(1, round(health_period_s * base_rate_hz))
        self._fsw_ctx = self._make_context(FRAMEWORK, NoParams(), {}, {})
        self._cmd_sub = bus.subscribe(COMMAND_TOPIC, depth=64, policy="keep_all", name=FRAMEWORK)
        self._fault_sub = (bus.subscribe(FAULT_PORT_TOPIC, depth=64, policy="keep_all", name=FRAMEWORK)
                           if allow_fault_injection else None)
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
            restart: RestartPolicy | None = None, factory: Callable[[], Component] | None = None) -> Runner:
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
        runner = Runner(component, factory or (lambda: component), group_name, ctx,
                        restart or RestartPolicy())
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

    def run_tick(self) -> None:
        """One base tick: commands, then every due rate group in order, then periodic health."""
        self.time_ns = self.tick * self.base_period_ns
        tick_wall_start = time.perf_counter_ns()
        self._fsw_ctx.time_ns = self.time_ns
        self._take_fault_injections()
        self._dispatch_commands()
        for group in self.groups.values():
            if self.tick % group.divider == 0:
                self._run_group(group, tick_wall_start)
        if self.tick % self._health_divider == self._health_divider - 1:
            self._publish_health()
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
        if runner.state is ComponentState.DISABLED:
            return 0, 0
        if runner.state is ComponentState.FAILED and not self._maybe_restart(runner):
            return 0, 0
        ctx = runner.ctx
        ctx.dt = ((self.time_ns - runner.last_step_ns) * 1e-9 if runner.last_step_ns >= 0
                  else group.period_ns * 1e-9)
        ctx.time_ns = self.time_ns
        ctx.tick = self.tick
        ctx.telemetry = {}
        start = time.perf_counter_ns()
        try:
            if not runner.started:
                runner.component.setup(ctx)
                runner.started = True
            self._execute_pending_commands(runner)
            if runner.injected is not None and runner.injected.kind == "crash":
                raise InjectedCrash(f"crash injected into {runner.component.name}")
            runner.component.step(ctx)
        except Exception as exc:
            self._fail(runner, exc)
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

    def _fail(self, runner: Runner, exc: BaseException) -> None:
        runner.state = ComponentState.FAILED
        runner.failures += 1
        runner.failed_at_ns = self.time_ns
        where = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
        place = f" at {where.filename.rsplit('/', 1)[-1]}:{where.lineno}" if where else ""
        runner.last_error = f"{type(exc).__name__}: {exc}{place}"
        self._fsw_ctx.event(Severity.FATAL, "component_failed",
                            f"component '{runner.component.name}' failed and is isolated: {runner.last_error}",
                            component=runner.component.name, error=runner.last_error,
                            failures=runner.failures)

    def _maybe_restart(self, runner: Runner) -> bool:
        policy = runner.policy
        if policy.mode == "never" or runner.restarts >= policy.max_restarts:
            return False
        if self.time_ns - runner.failed_at_ns < policy.delay_s * 1e9:
            return False
        runner.component = runner.factory()
        runner.ctx.params = runner.component.params
        runner.started = False
        runner.restarts += 1
        runner.state = ComponentState.OK
        self._fsw_ctx.event(Severity.WARNING_LO, "component_restarted",
                            f"component '{runner.component.name}' restarted "
                            f"({runner.restarts}/{policy.max_restarts})",
                            component=runner.component.name, restarts=runner.restarts)
        return True

    # -- fault injection (test port) -------------------------------------------------------------------

    def _take_fault_injections(self) -> None:
        if self._fault_sub is None:
            return
        for fault in self._fault_sub.drain():
            runner = self.runners.get(fault.component)
            if runner is None:
                self._fsw_ctx.event(Severity.WARNING_LO, "fault_unknown_component",
                                    f"fault injection for unknown component '{fault.component}' ignored")
                continue
            runner.injected = fault if fault.active and fault.kind != "clear" else None

    # -- commands --------------------------------------------------------------------------------------

    def _respond(self, cmd: Command, status: CommandStatus, message: str = "") -> None:
        self.bus.publish(RESPONSE_TOPIC, CommandResponse(
            header=Header(seq=cmd.cmd_seq, stamp_ns=self.time_ns, source=FRAMEWORK),
            opcode=cmd.opcode, cmd_seq=cmd.cmd_seq, status=str(status), message=message))
        if status is CommandStatus.UNAUTHORISED:
            self._fsw_ctx.event(Severity.WARNING_HI, "security_command_refused",
                                f"SECURITY: command {cmd.opcode!r} from session {cmd.session!r} refused: {message}",
                                opcode=cmd.opcode, session=cmd.session, reason=message)
            return
        severity = Severity.ACTIVITY_HI if status is CommandStatus.OK else Severity.WARNING_LO
        self._fsw_ctx.event(severity, f"command_{status.lower()}",
                            f"command {cmd.opcode} #{cmd.cmd_seq}: {status}" + (f" ({message})" if message else ""),
                            opcode=cmd.opcode, status=str(status))

    def _dispatch_commands(self) -> None:
        for cmd in self._cmd_sub.drain():
            self.dispatch(cmd)

    def dispatch(self, cmd: Command) -> None:
        """Validate a command now; queue it for its component's next step or run a framework command."""
        if self.command_filter is not None:
            ok, why = self.command_filter(cmd)
            if not ok:
                self._respond(cmd, CommandStatus.UNAUTHORISED, why)
                return
        target, _, name = cmd.opcode.partition(".")
        if target == FRAMEWORK:
            self._framework_command(cmd, name)
            return
        runner = self.runners.get(target)
        spec = type(runner.component).commands().get(name) if runner else None
        if runner is None or spec is None:
            self._respond(cmd, CommandStatus.INVALID_OPCODE, f"no command {cmd.opcode!r}")
            return
        try:
            args = msgspec.convert(cmd.args, spec.args_type, strict=False)
        except msgspec.ValidationError as exc:
            self._respond(cmd, CommandStatus.VALIDATION_ERROR, str(exc))
            return
        if runner.state is not ComponentState.OK:
            self._respond(cmd, CommandStatus.BUSY, f"component '{target}' is {runner.state}")
            return
        runner.pending.append((cmd, args, spec))

    def _execute_pending_commands(self, runner: Runner) -> None:
        while runner.pending:
            cmd, args, spec = runner.pending.popleft()
            try:
                message = spec.handler(runner.component, runner.ctx, args)
            except CommandBusy as exc:
                self._respond(cmd, CommandStatus.BUSY, str(exc))
            except CommandRefused as exc:
                self._respond(cmd, CommandStatus.VALIDATION_ERROR, str(exc))
            except Exception as exc:
                self._respond(cmd, CommandStatus.EXECUTION_ERROR, f"{type(exc).__name__}: {exc}")
            else:
                self._respond(cmd, CommandStatus.OK, message or "")

    def _framework_command(self, cmd: Command, name: str) -> None:
        handlers: dict[str, tuple[type[msgspec.Struct], Callable[[Any], str]]] = {
            "NOOP": (NoArgs, lambda a: "no-op"),
            "SET_PARAM": (SetParamArgs, self._cmd_set_param),
            "GET_PARAMS": (ComponentArgs, self._cmd_get_params),
            "RESTART": (ComponentArgs, self._cmd_restart),
            "DISABLE": (ComponentArgs, lambda a: self._cmd_set_state(a, ComponentState.DISABLED)),
            "ENABLE": (ComponentArgs, lambda a: self._cmd_set_state(a, ComponentState.OK)),
        }
        entry = handlers.get(name)
        if entry is None:
            self._respond(cmd, CommandStatus.INVALID_OPCODE, f"no command {cmd.opcode!r}")
            return
        args_type, handler = entry
        try:
            args = msgspec.convert(cmd.args, args_type, strict=False)
            message = handler(args)
        except (msgspec.ValidationError, ParameterError, KeyError) as exc:
            self._respond(cmd, CommandStatus.VALIDATION_ERROR, str(exc).strip("'\""))
            return
        self._respond(cmd, CommandStatus.OK, message)

    def _runner(self, name: str) -> Runner:
        runner = self.runners.get(name)
        if runner is None:
            raise KeyError(f"unknown component {name!r}")
        return runner

    def _cmd_set_param(self, args: SetParamArgs) -> str:
        runner = self._runner(args.component)
        runner.component.params = update_params(args.component, runner.component.params, args.name, args.value)
        runner.ctx.params = runner.component.params
        runner.component.on_params_changed(runner.ctx)
        return f"{args.component}.{args.name} = {args.value!r}"

    def _cmd_get_params(self, args: ComponentArgs) -> str:
        runner = self._runner(args.component)
        return msgspec.json.encode(runner.component.params).decode()

    def _cmd_restart(self, args: ComponentArgs) -> str:
        runner = self._runner(args.component)
        runner.component = runner.factory()
        runner.ctx.params = runner.component.params
        runner.started = False
        runner.state = ComponentState.OK
        return f"{args.component} restarted by command"

    def _cmd_set_state(self, args: ComponentArgs, state: ComponentState) -> str:
        runner = self._runner(args.component)
        runner.state = state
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

    @property
    def total_overruns(self) -> int:
        return sum(g.overruns for g in self.groups.values())


class SetParamArgs(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    component: str
    name: str
    value: Any


class ComponentArgs(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    component: str


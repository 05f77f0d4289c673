"""Test harness: one component on a simulated clock, fed given inputs; its outputs, events, telemetry
and command responses are captured for assertions (in the spirit of F Prime's generated testers)."""

from __future__ import annotations

from typing import Any

from bus.inprocess import InProcessBus
from fsw.clock import SimClock
from fsw.component import Component
from fsw.messages import Header, Message, with_header
from fsw.msgs.core import Command, CommandResponse, ComponentFault, Event, Severity, TelemetryFrame
from fsw.params import load_params
from fsw.scheduler import COMMAND_TOPIC, FAULT_PORT_TOPIC, RESPONSE_TOPIC, RateGroupSpec, RestartPolicy, Scheduler

INPUT_PREFIX = "/test/in/"


class ComponentHarness:
    """Runs `cls` alone at `rate_hz`; every input port listens on `/test/in/<port>`."""

    def __init__(self, cls: type[Component], *, params: dict[str, Any] | None = None, rate_hz: float = 10.0,
                 seed: int = 0, name: str = "uut", restart: RestartPolicy | None = None,
                 allow_fault_injection: bool = False) -> None:
        self.bus = InProcessBus()
        self.clock = SimClock()
        self.scheduler = Scheduler(self.bus, base_rate_hz=rate_hz, groups=[RateGroupSpec("test", rate_hz)],
                                   clock=self.clock, seed=seed, allow_fault_injection=allow_fault_injection)
        self.name = name
        self.params = load_params(name, cls.params_type, params or {})
        self.messages: list[tuple[str, Any]] = []
        self.bus.tap(lambda topic, msg: self.messages.append((topic, msg)))
        inputs = {port: [INPUT_PREFIX + port] for port in cls.inputs()}
        self.runner = self.scheduler.add(cls(name, self.params), group="test", inputs=inputs,
                                         restart=restart or RestartPolicy(mode="never"),
                                         factory=lambda params: cls(name, params))
        self._cmd_seq = 0

    @property
    def component(self) -> Component:
        return self.runner.component

    @property
    def time_s(self) -> float:
        return self.scheduler.tick * self.scheduler.base_period_ns * 1e-9

    @property
    def snapshot(self) -> Any:
        """The component's last good state as the framework keeps it (None if it keeps none)."""
        return self.runner.snapshot

    def inject(self, kind: str, *, factor: float = 1.0) -> None:
        """Inject a fault on the test port (`crash`, `hang`, `slow` or `clear`), taken at the next tick.
        Needs `allow_fault_injection=True`; a crash is then answered by the `restart` policy."""
        if not self.scheduler.allow_fault_injection:
            raise ValueError("fault injection needs ComponentHarness(..., allow_fault_injection=True)")
        self.bus.publish(FAULT_PORT_TOPIC, ComponentFault(component=self.name, kind=kind, factor=factor,
                                                          active=kind != "clear"))

    def restart(self, *, warm: bool = True) -> None:
        """Replace the component by a new instance now, as an automatic restart does (`warm`: restored from
        its last snapshot at its next step) or as the ground's RESTART does (from scratch)."""
        self.scheduler.restart_component(self.name, warm=warm)

    def send(self, port: str, msg: Message, *, stamp_ns: int | None = None) -> None:
        """Deliver `msg` to input `port` now (stamped with the current time unless given)."""
        if port not in type(self.component).inputs():
            raise ValueError(f"{type(self.component).__name__} has no input {port!r}")
        stamp = self.scheduler.tick * self.scheduler.base_period_ns if stamp_ns is None else stamp_ns
        self.bus.publish(INPUT_PREFIX + port, with_header(msg, Header(seq=0, stamp_ns=stamp, source="test")))

    def step(self, n: int = 1) -> None:
        """Run `n` ticks (one step of the component each)."""
        self.scheduler.run(max_ticks=n)

    def run_for(self, seconds: float) -> None:
        self.scheduler.run(seconds)

    def outputs(self, port: str) -> list[Any]:
        topic = self.runner.ctx._output_topics[port]
        return [m for t, m in self.messages if t == topic]

    def last(self, port: str) -> Any:
        out = self.outputs(port)
        if not out:
            raise AssertionError(f"no message on output {port!r}")
        return out[-1]

    def events(self, event_id: str | None = None, *, min_severity: Severity = Severity.DIAGNOSTIC) -> list[Event]:
        return [m for _, m in self.messages if isinstance(m, Event)
                and (event_id is None or m.event_id == event_id) and Severity[m.severity] >= min_severity]

    def telemetry(self, channel: str) -> list[Any]:
        return [m.values[channel] for t, m in self.messages
                if isinstance(m, TelemetryFrame) and m.component == self.name and channel in m.values]

    def command(self, name: str, /, **args: Any) -> CommandResponse:
        """Send command `<component>.<name>`, run one tick, and return its response."""
        self._cmd_seq += 1
        seq = self._cmd_seq
        opcode = name if "." in name else f"{self.name}.{name}"
        self.bus.publish(COMMAND_TOPIC, Command(opcode=opcode, args=args, cmd_seq=seq))
        self.step()
        responses = [m for t, m in self.messages if t == RESPONSE_TOPIC and m.cmd_seq == seq]
        if not responses:
            raise AssertionError(f"no response to command {opcode}")
        result: CommandResponse = responses[-1]
        return result

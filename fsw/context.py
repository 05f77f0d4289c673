"""What a component sees during `step`: time, dt, its inputs, emit, events, telemetry, a seeded RNG."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from fsw.component import Input, Output, Telemetry, TelemetryValue
from fsw.events import EventThrottle
from fsw.messages import Header, Message, freeze_arrays, with_header
from fsw.msgs.core import Event, Severity
from fsw.msgs.foxglove import Time

if TYPE_CHECKING:
    from bus.base import Subscription
    from fsw.params import Params

M = TypeVar("M", bound=Message)

EVENTS_TOPIC = "/fsw/events"

Publish = Callable[[str, Message], None]


class InputBinding:
    """The subscriptions feeding one input port (several when it fans in) and its last value."""

    def __init__(self, port: Input[Any], subs: list[Subscription]) -> None:
        self.port = port
        self.subs = subs
        self.latest: Message | None = None
        self.latest_ns = -1

    def take_new(self) -> list[Message]:
        if len(self.subs) == 1:
            items = self.subs[0].drain()
        else:
            items = [m for s in self.subs for m in s.drain()]
            items.sort(key=lambda m: m.header.stamp_ns)
        if items:
            self.latest = items[-1]
            self.latest_ns = items[-1].header.stamp_ns
        return items


class StepContext:
    """Handed to `Component.step`. Time is simulated or real depending on the scheduler's clock."""

    def __init__(self, name: str, params: Params, rng: np.random.Generator, publish: Publish,
                 throttle: EventThrottle, output_topics: dict[str, str],
                 inputs: dict[str, InputBinding], stop: Callable[[str], None] | None = None) -> None:
        self.name = name
        self.params = params
        self.rng = rng
        self.time_ns = 0
        self.dt = 0.0
        self.tick = 0
        self._publish = publish
        self._throttle = throttle
        self._output_topics = output_topics
        self._inputs = inputs
        self._stop = stop
        self._seq: dict[str, int] = {}
        self.telemetry: dict[str, TelemetryValue] = {}

    @property
    def t(self) -> float:
        """Current time in seconds."""
        return self.time_ns * 1e-9

    def latest(self, port: Input[M]) -> M | None:
        """The newest message ever received on `port` (None before the first); empties its queue."""
        binding = self._inputs.get(port.name)
        if binding is None:
            return None
        binding.take_new()
        return binding.latest  # type: ignore[return-value]

    def new(self, port: Input[M]) -> list[M]:
        """Every message queued on `port` since the last step, oldest first."""
        binding = self._inputs.get(port.name)
        if binding is None:
            return []
        return binding.take_new()  # type: ignore[return-value]

    def age_s(self, port: Input[Any]) -> float:
        """Seconds since the newest message on `port` was stamped (inf if none yet)."""
        binding = self._inputs.get(port.name)
        if binding is None or binding.latest_ns < 0:
            return float("inf")
        return (self.time_ns - binding.latest_ns) * 1e-9

    def connected(self, port: Input[Any]) -> bool:
        return port.name in self._inputs

    @property
    def output_topics(self) -> dict[str, str]:
        """Output port name -> the topic it publishes on (a copy)."""
        return dict(self._output_topics)

    def emit(self, port: Output[M], msg: M) -> None:
        """Publish `msg` on the output's topic, stamped with this step's time and a sequence number."""
        topic = self._output_topics[port.name]
        seq = self._seq.get(port.name, 0) + 1
        self._seq[port.name] = seq
        stamped = with_header(msg, Header(seq=seq, stamp_ns=self.time_ns, source=self.name))
        freeze_arrays(stamped)
        self._publish(topic, stamped)

    def event(self, severity: Severity, event_id: str, message: str, **args: Any) -> None:
        """Report an event (throttled when it repeats) on `/fsw/events`."""
        admit, suppressed = self._throttle.admit(self.name, event_id, self.time_ns)
        if not admit:
            return
        if suppressed:
            message = f"{message} ({suppressed} similar events suppressed)"
        self.event_unthrottled(severity, event_id, message, **args)

    def event_unthrottled(self, severity: Severity, event_id: str, message: str, **args: Any) -> None:
        """Report an event that must never be suppressed (the framework's reports of failed, hung and
        critical components, each bounded by a restart limit). Components use `event`."""
        seq = self._seq.get("__events__", 0) + 1
        self._seq["__events__"] = seq
        ev = Event(header=Header(seq=seq, stamp_ns=self.time_ns, source=self.name),
                   timestamp=Time.from_ns(self.time_ns), level=severity.log_level, message=message,
                   name=self.name, severity=severity.name, event_id=event_id, args=args)
        self._publish(EVENTS_TOPIC, ev)

    def request_stop(self, reason: str) -> None:
        """Ask the framework to end the run after this tick (e.g. the simulated mission is over)."""
        if self._stop is not None:
            self._stop(reason)

    def tlm(self, channel: Telemetry, value: TelemetryValue) -> None:
        """Set a declared telemetry channel for this step (published after the step)."""
        self.telemetry[channel.name] = value

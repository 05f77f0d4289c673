"""Framework messages: events, telemetry frames, health, commands, clock, test-port fault injection."""

from __future__ import annotations

import enum
from typing import Any, ClassVar

import msgspec

from fsw.messages import Message
from fsw.msgs.foxglove import Time


class Severity(enum.IntEnum):
    """Event severities (F Prime's), ordered from least to most severe."""

    DIAGNOSTIC = 0
    ACTIVITY_LO = 1
    ACTIVITY_HI = 2
    WARNING_LO = 3
    WARNING_HI = 4
    FATAL = 5

    @property
    def log_level(self) -> int:
        """The foxglove.Log level: 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL."""
        return _LOG_LEVEL[self]


_LOG_LEVEL = {
    Severity.DIAGNOSTIC: 1,
    Severity.ACTIVITY_LO: 2,
    Severity.ACTIVITY_HI: 2,
    Severity.WARNING_LO: 3,
    Severity.WARNING_HI: 4,
    Severity.FATAL: 5,
}


class Event(Message, frozen=True, kw_only=True):
    """An event, shaped as foxglove.Log so the Log panel shows it; `severity` and `event_id` add detail."""

    foxglove_schema: ClassVar[str | None] = "foxglove.Log"
    timestamp: Time = Time()
    level: int = 2
    message: str = ""
    name: str = ""
    file: str = ""
    line: int = 0
    severity: str = "ACTIVITY_LO"
    event_id: str = ""
    args: dict[str, Any] = {}


class TelemetryFrame(Message, frozen=True, kw_only=True):
    """Values of a component's declared telemetry channels set during one step."""

    component: str
    values: dict[str, float | int | bool | str]


class ComponentHealth(msgspec.Struct, frozen=True, kw_only=True):
    """Health of one component as the scheduler sees it."""

    name: str
    group: str
    state: str
    steps: int
    last_step_ns: int
    failures: int
    restarts: int
    overruns: int


class HealthReport(Message, frozen=True, kw_only=True):
    """Periodic health of every component and rate group (consumed by FDIR)."""

    components: list[ComponentHealth]
    group_overruns: dict[str, int]


class GroupTiming(Message, frozen=True, kw_only=True):
    """Wall-clock execution times of one rate group's components since the last report (microseconds).

    Not deterministic by nature: replay comparisons skip it (see `nondeterministic`).
    """

    nondeterministic: ClassVar[bool] = True
    group: str
    cycles: int
    overruns: int
    exec_mean_us: dict[str, float]
    exec_max_us: dict[str, float]
    group_max_us: float


class Command(Message, frozen=True, kw_only=True):
    """A command for a component: opcode `component.NAME` (or `fsw.NAME`), arguments by name."""

    opcode: str
    args: dict[str, Any] = {}
    cmd_seq: int = 0
    session: str = ""
    nonce: str = ""
    signature: str = ""


class CommandStatus(enum.StrEnum):
    OK = "OK"
    INVALID_OPCODE = "INVALID_OPCODE"
    VALIDATION_ERROR = "VALIDATION_ERROR"
    BUSY = "BUSY"
    EXECUTION_ERROR = "EXECUTION_ERROR"
    UNAUTHORISED = "UNAUTHORISED"


class CommandResponse(Message, frozen=True, kw_only=True):
    opcode: str
    cmd_seq: int
    status: str
    message: str = ""


class ClockTick(Message, frozen=True, kw_only=True):
    """Distributed simulated time (as ROS `/clock`): the tick every lock-stepped process runs next."""

    tick: int
    time_ns: int
    sent: dict[str, int] = {}


class ComponentFault(Message, frozen=True, kw_only=True):
    """Test-port fault injection into a flight component (only honoured when the deployment allows it).

    kind: `crash` (step raises), `hang` (step overruns its deadline), `slow` (step costs `factor` x its
    period); `clear` removes an injected fault.
    """

    component: str
    kind: str
    factor: float = 1.0
    active: bool = True

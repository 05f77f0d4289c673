"""The component model: declared ports, parameters, telemetry and commands; a `step` given a context.

Modelled on Drake's LeafSystem (a component *declares* its ports and periodic update; the framework
owns the loop) and F Prime components (rate groups, events, telemetry channels, commands). A component
never reads wall time, global random state or the bus: everything comes through its `StepContext`.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar, Generic, TypeVar

import msgspec

from fsw.messages import Message
from fsw.params import NoParams, Params

if TYPE_CHECKING:
    from fsw.context import StepContext
    from fsw.deployment import WiringGraph

M = TypeVar("M", bound=Message)


class Overflow(enum.StrEnum):
    """What an input queue does when full: drop the oldest (keep latest N) or refuse the newest."""

    KEEP_LATEST = "keep_latest"
    KEEP_ALL = "keep_all"


class Input(Generic[M]):
    """A typed input port. `depth` and `overflow` size its queue; `required` inputs must be connected."""

    def __init__(self, msg_type: type[M], *, required: bool = True, depth: int = 1,
                 overflow: Overflow = Overflow.KEEP_LATEST, doc: str = "") -> None:
        if depth < 1:
            raise ValueError(f"input queue depth must be >= 1, got {depth}")
        self.msg_type = msg_type
        self.required = required
        self.depth = depth
        self.overflow = overflow
        self.doc = doc
        self.name = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __repr__(self) -> str:
        return f"Input({self.msg_type.__name__}, name={self.name!r})"


class Output(Generic[M]):
    """A typed output port, published on `topic` (default `/<component>/<port>`)."""

    def __init__(self, msg_type: type[M], *, topic: str | None = None, doc: str = "") -> None:
        self.msg_type = msg_type
        self.topic = topic
        self.doc = doc
        self.name = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __repr__(self) -> str:
        return f"Output({self.msg_type.__name__}, name={self.name!r})"


TelemetryValue = float | int | bool | str


class Telemetry:
    """A declared telemetry channel, named `<component>.<attribute>` in the telemetry stream."""

    def __init__(self, value_type: type[TelemetryValue], *, units: str = "", doc: str = "") -> None:
        if value_type not in (float, int, bool, str):
            raise ValueError(f"telemetry channels carry float, int, bool or str, not {value_type}")
        self.value_type = value_type
        self.units = units
        self.doc = doc
        self.name = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name


class CommandBusy(Exception):
    """Raised by a command handler that cannot take the command now (answered BUSY)."""


class CommandRefused(Exception):
    """Raised by a command handler whose preconditions do not hold (answered VALIDATION_ERROR)."""


class NoArgs(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Arguments of a command that takes none."""


CommandHandler = Callable[[Any, "StepContext", Any], str | None]


class CommandSpec:
    """A command a component accepts: its name and argument struct (validated before execution)."""

    def __init__(self, name: str, args_type: type[msgspec.Struct], handler: CommandHandler) -> None:
        self.name = name
        self.args_type = args_type
        self.handler = handler


def command(name: str, args: type[msgspec.Struct] = NoArgs) -> Callable[[CommandHandler], CommandHandler]:
    """Mark a component method as the handler of command `name` with arguments `args`.

    The handler runs in the component's own step (as in F Prime), gets the context and the validated
    arguments, and returns an optional message; it raises CommandBusy or CommandRefused to say no.
    """

    def mark(handler: CommandHandler) -> CommandHandler:
        handler._fsw_command = CommandSpec(name, args, handler)  # type: ignore[attr-defined]
        return handler

    return mark


class Component:
    """Base class of every component (flight software and simulated hardware alike)."""

    rate_group: ClassVar[str] = ""
    hardware: ClassVar[bool] = False
    """True for (simulated) hardware: re-simulation replays its recorded outputs instead of running it."""
    params_type: ClassVar[type[Params]] = NoParams
    critical: ClassVar[bool] = False
    """True for a component the rover must not move without (FDIR): when it stays FAILED after its restarts,
    or hangs, the framework puts the rover in a safe stop. A deployment can mark others (`critical = true`)."""

    def __init__(self, name: str, params: Params) -> None:
        self.name = name
        self.params = params

    def setup(self, ctx: StepContext) -> None:
        """Called once before the first step (and after a restart)."""

    def snapshot(self) -> msgspec.Struct | None:
        """The state to resume from if this instance fails, taken by the framework after every step that
        completed (None: nothing new to keep; the previous snapshot stays). It must share no mutable data
        with the instance (copy arrays), because the instance goes on changing and the snapshot must not."""
        return None

    def restore(self, state: msgspec.Struct) -> None:
        """Resume from `state`, the last snapshot of the instance that failed: called on the new instance
        after an automatic restart, after `setup` and before its first step. Raise ValueError if `state`
        cannot be used; the restart then goes on from scratch."""

    def step(self, ctx: StepContext) -> None:
        """One periodic update at the component's rate group."""
        raise NotImplementedError(f"{type(self).__name__}.step")

    def on_params_changed(self, ctx: StepContext) -> None:
        """Called after a parameter was changed by command."""

    @classmethod
    def inputs(cls) -> dict[str, Input[Any]]:
        return {k: v for k, v in _class_attrs(cls).items() if isinstance(v, Input)}

    @classmethod
    def outputs(cls) -> dict[str, Output[Any]]:
        return {k: v for k, v in _class_attrs(cls).items() if isinstance(v, Output)}

    @classmethod
    def telemetry_channels(cls) -> dict[str, Telemetry]:
        return {k: v for k, v in _class_attrs(cls).items() if isinstance(v, Telemetry)}

    @classmethod
    def commands(cls) -> dict[str, CommandSpec]:
        found: dict[str, CommandSpec] = {}
        for value in _class_attrs(cls).values():
            spec = getattr(value, "_fsw_command", None)
            if isinstance(spec, CommandSpec):
                found[spec.name] = spec
        return found

    @classmethod
    def check_wiring(cls, name: str, params: Params, graph: WiringGraph) -> list[str]:
        """Problems with how instance `name` (with `params`) is wired into the whole deployment `graph`
        (published topics and their types, declared telemetry channels, connected inputs), one message
        each; called when a deployment is loaded, so what would fail silently at run time is refused.
        The framework already checks ports and types; override this for what only the component knows
        (e.g. FDIR: the telemetry channels its table names)."""
        return []

    @classmethod
    def files_read(cls, params: Params) -> list[tuple[str, str, bytes]]:
        """Files this component reads that its parameters name only by name (a shipped table, a package
        resource), as (attachment name, media type, content), so a recording can carry its run. Files
        named by a path parameter are found by the recorder itself."""
        return []


def _class_attrs(cls: type) -> dict[str, Any]:
    attrs: dict[str, Any] = {}
    for klass in reversed(cls.__mro__):
        attrs.update(vars(klass))
    return attrs

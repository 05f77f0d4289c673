"""Deployment files: which components run, in which rate groups, with which parameters and connections.

A TOML file is decoded into typed specs and checked completely before anything starts: an unknown
component, a type mismatch on a connection, an unconnected required input or a bad parameter is an
error naming the file and the entry (`fsw check FILE`).

The whole graph is resolved: a connection written as a topic (`from = "/vehicle/imu"`) must name a
topic some component publishes (its output port's message type), one the framework publishes
(`/fsw/health`, `/fsw/events`, `/tlm/<component>`, ...), or one declared as coming from outside the
deployment:

```toml
[[externals]]                     # e.g. a flight-only deployment fed by a simulator elsewhere
topic = "/vehicle/imu"
type = "ImuSample"                # a message type in fsw.msgs, or its qualified name module.Class
```

and its type must fit the input port. A misspelling is refused with the nearest names. Then each
component checks its own wiring (`Component.check_wiring`, e.g. FDIR resolves its table's channels
against the declared telemetry). Numbers are finite everywhere, part names are identifiers, and a
split deployment has exactly one clock leader that runs components.

A file may `extends = "other.toml"` (a path relative to it): it is that file with its own top-level
keys in place of the other's, and its `[params.<component>]` tables merged over the parameters of the
components it inherits, so a variant (a split over processes, another CAN interface) states only
what differs. What runs, and what a run records, is the merged deployment.

Secure by default: a deployment requires signed ground commands (fsw.security) unless it is a test
deployment that says otherwise, and only a test deployment may allow fault injection:

```toml
[scheduler]
test_deployment = true            # for tests and campaigns only: may allow faults and unsigned commands
allow_fault_injection = true      # the test port /sim/component_faults and fsw.INJECT_FAULT

[security]
require_signed_commands = true    # the default
rover_id = "rover0"               # the rover the commands must name (default: bus.options.rover_id)
keys_file = "~/.config/rover-fsw/keys/rover.toml"   # sessions the rover trusts (mode 0600); default:
                                  # a key made for this run only (printed when the local console opens)
replay_state_file = ""            # high-water marks (default: beside keys_file)
local_console = true              # a single-process run opens `fsw command`'s endpoint on 127.0.0.1
```
"""

from __future__ import annotations

import difflib
import functools
import importlib
import math
import pkgutil
import re
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import msgspec
import tomli_w

import fsw.msgs
from bus import BACKENDS
from fsw import registry
from fsw.component import Component
from fsw.context import EVENTS_TOPIC
from fsw.epoch import epoch_from_setting
from fsw.messages import Message
from fsw.msgs.core import Command, CommandResponse, Event, GroupTiming, HealthReport, TelemetryFrame
from fsw.msgs.mission import StopCommanded
from fsw.params import ParameterError, Params, load_params
from fsw.scheduler import (
    COMMAND_TOPIC,
    HEALTH_TOPIC,
    RESPONSE_TOPIC,
    SECURITY_TOPIC,
    TIMING_TOPIC,
    RateGroupSpec,
    RestartPolicy,
)
from fsw.security import DEFAULT_ROVER_ID, NAME_PATTERN


class DeploymentError(ValueError):
    """A deployment file was refused; the message names the file and the entry."""


RECORDER_COMPRESSIONS = ("lz4", "zstd", "none")
"""What `recorder.compression` may be (the MCAP chunk compressions the recorder writes)."""

Positive = Annotated[float, msgspec.Meta(gt=0)]
PositiveInt = Annotated[int, msgspec.Meta(gt=0)]

MAX_DURATION_S = 1e7
"""Longest run (116 days): simulated time is int64 nanoseconds, and a run is a traverse, not a mission."""
MAX_BASE_RATE_HZ = 10_000.0
"""Fastest base tick (100 us): the scheduler steps in Python, so anything faster is no real rate."""
MAX_CHUNK_SIZE = 1 << 30
"""Largest MCAP chunk the recorder buffers in memory (1 GiB)."""

FRAMEWORK_TOPICS: dict[str, type[Message]] = {
    HEALTH_TOPIC: HealthReport,
    TIMING_TOPIC: GroupTiming,
    EVENTS_TOPIC: Event,
    COMMAND_TOPIC: Command,
    RESPONSE_TOPIC: CommandResponse,
    "/fsw/stops": StopCommanded,
    SECURITY_TOPIC: TelemetryFrame,
}
"""Topics the framework itself publishes (the scheduler, the command path, events, safe stops), besides
`/tlm/<component>` (a TelemetryFrame for each component that declares telemetry)."""

IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
PLAIN_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+\-]*")
"""A deployment name: it names output folders (runs/<name>-<seed>), so no separators, no leading dot."""


class RateGroupEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    name: str
    rate_hz: float


class RestartEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    mode: str = "on_failure"
    max_restarts: int = 3
    delay_s: float = 1.0


class ComponentEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    name: str
    type: str
    group: str = ""
    params: dict[str, Any] = {}
    outputs: dict[str, str] = {}
    restart: RestartEntry = RestartEntry()
    part: str = ""
    critical: bool | None = None
    """Safe-stop the rover when this component hangs or stays FAILED (None: as its type says; FDIR is)."""


class ConnectionEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True, rename={"src": "from"}):
    src: str
    to: str


class SchedulerEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    base_rate_hz: Positive = 100.0
    health_period_s: Positive = 1.0
    allow_fault_injection: bool = False
    """Honour the fault-injection test port and fsw.INJECT_FAULT; only in a test deployment."""
    test_deployment: bool = False
    """A deployment for tests and campaigns, never for a rover: may allow faults and unsigned commands."""


class BusEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    backend: str = "inprocess"
    options: dict[str, Any] = {}


class RecorderEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    enabled: bool = True
    compression: str = "lz4"
    chunk_size: PositiveInt = 1 << 20
    flush_interval_s: Positive = 1.0
    exclude: list[str] = []
    epoch: str = ""
    """Where recorded times start: "" 2030-01-01T00:00:00Z for a simulated run and the wall-clock start
    for a real-time one, "wall" the wall-clock start, or an ISO 8601 UTC time (summary.json keeps run time)."""


class SecurityEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    require_signed_commands: bool = True
    rover_id: str = ""
    """The rover id signed commands must name; empty: the bus's `rover_id` option, else "rover0"."""
    keys_file: str = ""
    """The sessions the rover trusts (fsw.keys format, mode 0600); relative to the deployment file. Empty:
    a key made for this run alone (for its local console), kept outside the checkout."""
    replay_state_file: str = ""
    """Where the per-session high-water marks persist; empty: beside `keys_file`."""
    local_console: bool = False
    """A single-process run opens a zenoh endpoint on a free 127.0.0.1 port for `fsw command`."""


def rover_id_of(spec: DeploymentFile) -> str:
    """The rover id commands must name: `security.rover_id`, else the bus's `rover_id`, else "rover0"."""
    if spec.security.rover_id:
        return spec.security.rover_id
    bus_id = spec.bus.options.get("rover_id")
    return bus_id if isinstance(bus_id, str) and bus_id else DEFAULT_ROVER_ID


class ExternalEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A topic that comes from outside this deployment, with its message type (a name in fsw.msgs, or
    `module.Class`)."""

    topic: str
    type: str
    doc: str = ""


class PartEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    name: str
    components: list[str] = []
    record: bool = False
    clock_leader: bool = False


class DeploymentFile(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    name: str
    description: str = ""
    seed: Annotated[int, msgspec.Meta(ge=0)] = 0
    duration_s: Positive = 10.0
    scheduler: SchedulerEntry = SchedulerEntry()
    rate_groups: list[RateGroupEntry] = []
    bus: BusEntry = BusEntry()
    recorder: RecorderEntry = RecorderEntry()
    components: list[ComponentEntry] = []
    connections: list[ConnectionEntry] = []
    externals: list[ExternalEntry] = []
    parts: list[PartEntry] = []
    security: SecurityEntry = SecurityEntry()


@dataclass
class ComponentPlan:
    """A validated component: its class, parameters, group, input topics and output topics."""

    entry: ComponentEntry
    cls: type[Component]
    params: Params
    group: str
    inputs: dict[str, list[str]] = field(default_factory=dict)
    outputs: dict[str, str] = field(default_factory=dict)

    def build(self, params: Params | None = None) -> Component:
        """A new instance, with the deployment's parameters or (on a restart) the live ones."""
        return self.cls(self.entry.name, self.params if params is None else params)

    @property
    def restart(self) -> RestartPolicy:
        r = self.entry.restart
        return RestartPolicy(r.mode, r.max_restarts, r.delay_s, self.entry.critical)


@dataclass(frozen=True)
class WiringGraph:
    """What a deployment publishes and declares, given to each component's `check_wiring`: every topic
    with its message type, every declared telemetry channel (`<component>.<name>`) with its value type,
    and the topics connected to each component's inputs."""

    topics: Mapping[str, type[Message]]
    telemetry: Mapping[str, type]
    inputs: Mapping[str, Mapping[str, list[str]]]

    def connected(self, component: str, port: str) -> tuple[str, ...]:
        """The topics connected to `component.port` (empty when it is not connected)."""
        return tuple(self.inputs.get(component, {}).get(port, ()))


@dataclass
class Deployment:
    """A deployment that passed every check, ready to be built into a running system."""

    source: str
    spec: DeploymentFile
    groups: list[RateGroupSpec]
    plans: list[ComponentPlan]
    text: str = ""
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)

    def plan(self, name: str) -> ComponentPlan:
        for p in self.plans:
            if p.entry.name == name:
                return p
        known = ", ".join(p.entry.name for p in self.plans) or "none"
        raise DeploymentError(f"{self.source}: no component {name!r} (components: {known})")

    def part(self, name: str) -> PartEntry:
        for p in self.spec.parts:
            if p.name == name:
                return p
        known = ", ".join(p.name for p in self.spec.parts) or "none"
        raise DeploymentError(f"{self.source}: no part {name!r} (parts: {known})")


_TOPIC = re.compile(r"^/[A-Za-z0-9_/.\-]+$")


def load(path: str | Path, *, overrides: dict[str, dict[str, Any]] | None = None) -> Deployment:
    """Read, decode and validate a deployment file. `overrides` maps component -> parameter values."""
    p = Path(path)
    return loads(_read(p, source=str(p)), source=str(p), overrides=overrides, path=p)


def read_table(path: str | Path) -> dict[str, Any]:
    """A deployment file as a TOML table, with the file it extends merged in (not validated)."""
    p = Path(path)
    return _extended(_parse(_read(p, source=str(p)), source=str(p)), source=str(p), path=p)


def loads(text: bytes | str, *, source: str = "<deployment>", overrides: dict[str, dict[str, Any]] | None = None,
          path: Path | None = None) -> Deployment:
    """Decode and validate deployment TOML text (`path`: the file it came from, which a file it extends
    is relative to)."""
    raw = text.decode() if isinstance(text, bytes) else text
    table = _parse(raw, source=source)
    if "extends" in table:
        table = _extended(table, source=source, path=path)
        raw = tomli_w.dumps(table)
    try:
        spec = msgspec.convert(table, type=DeploymentFile)
    except msgspec.ValidationError as exc:
        raise DeploymentError(f"{source}: {_entry_error(str(exc), table)}") from exc
    _validate_settings(spec, source)
    _refuse_non_finite(table, source, "")
    for component, values in (overrides or {}).items():
        _refuse_non_finite(values, source, f"parameter override {component}.")
    dep = validate(spec, source=source, overrides=overrides)
    dep.text = raw
    return dep


_AT = re.compile(r"^(?P<reason>.*) - at `\$\.?(?P<key>[^`]*)`$", re.DOTALL)
_STEP = re.compile(r"\.?([^.\[]+)|\[(\d+)\]")


def _entry_error(text: str, table: dict[str, Any]) -> str:
    """A msgspec validation message as `key: reason, got value` (the value looked up in the TOML table)."""
    at = _AT.match(text)
    if at is None:
        return text[:1].lower() + text[1:]
    key, reason = at["key"], at["reason"][:1].lower() + at["reason"][1:]
    value: Any = table
    for name, index in _STEP.findall(key):
        try:
            value = value[int(index)] if index else value[name]
        except (KeyError, IndexError, TypeError):
            return f"{key}: {reason}"
    if isinstance(value, dict):
        return f"{key}: {reason}"
    return f"{key}: {reason} ({value!r})" if ", got `" in reason else f"{key}: {reason}, got {value!r}"


def non_finite(value: Any, key: str = "") -> tuple[str, float] | None:
    """The first NaN or infinity in a TOML value (tables and arrays searched in order) as (key, value),
    e.g. `("start.yaw_deg", nan)`; None when every number is finite. TOML has `nan` and `inf`, and no
    setting of this project means anything with them."""
    if isinstance(value, float) and not math.isfinite(value):
        return key, value
    items: Iterable[tuple[str, Any]] = ()
    if isinstance(value, dict):
        items = ((f"{key}.{k}" if key else str(k), v) for k, v in value.items())
    elif isinstance(value, list | tuple):
        items = ((f"{key}[{i}]", v) for i, v in enumerate(value))
    for sub_key, sub_value in items:
        found = non_finite(sub_value, sub_key)
        if found is not None:
            return found
    return None


def _refuse_non_finite(value: Any, source: str, prefix: str) -> None:
    found = non_finite(value)
    if found is not None:
        key, number = found
        raise DeploymentError(f"{source}: {prefix}{key}: must be a finite number, got {number}")


def _read(path: Path, *, source: str) -> str:
    try:
        return path.read_text()
    except OSError as exc:
        raise DeploymentError(f"{source}: cannot read deployment file: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise DeploymentError(f"{source}: not UTF-8 text: {exc}") from exc


def _parse(text: str, *, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DeploymentError(f"{source}: not valid TOML: {exc}") from exc


def _extended(table: dict[str, Any], *, source: str, path: Path | None,
              chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """`table` (read from `path`) with what it `extends` merged in, recursively, refusing cycles."""
    if "extends" not in table:
        return table
    table = dict(table)
    name = table.pop("extends")
    if not isinstance(name, str) or not name or "\0" in name:
        raise DeploymentError(f"{source}: extends: expected a deployment file name, got {name!r}")
    if path is None:
        raise DeploymentError(f"{source}: extends {name!r}: only a deployment read from a file can extend another")
    chain = chain or (path.resolve(),)
    base_path = (path.parent / name).resolve()
    if base_path in chain:
        cycle = " -> ".join(p.name for p in (*chain, base_path))
        raise DeploymentError(f"{source}: extends {name!r}: a cycle ({cycle})")
    base = _extended(_parse(_read(base_path, source=f"{source}: extends {name!r}"), source=str(base_path)),
                     source=str(base_path), path=base_path, chain=(*chain, base_path))
    params = table.pop("params", {})
    if not isinstance(params, dict):
        raise DeploymentError(f"{source}: params: expected tables of parameters per component, got {params!r}")
    merged = {**base, **table}
    components = [dict(c) if isinstance(c, dict) else c for c in merged.get("components", [])]
    by_name = {c.get("name"): c for c in components if isinstance(c, dict)}
    for component, values in params.items():
        if component not in by_name:
            known = ", ".join(str(n) for n in by_name) or "none"
            raise DeploymentError(f"{source}: params.{component}: no such component in {name} (components: {known})")
        if not isinstance(values, dict):
            raise DeploymentError(f"{source}: params.{component}: expected a table of parameters, got {values!r}")
        by_name[component]["params"] = {**by_name[component].get("params", {}), **values}
    merged["components"] = components
    return merged


def validate(spec: DeploymentFile, *, source: str,
             overrides: dict[str, dict[str, Any]] | None = None) -> Deployment:
    """Every check that can be made before anything runs."""
    if not PLAIN_NAME.fullmatch(spec.name):
        raise DeploymentError(f"{source}: name: {spec.name!r} is not a plain name (letters, digits, _ . + -, "
                              f"not starting with a dot): it names output folders")
    _validate_settings(spec, source)
    groups = _validate_groups(spec, source)
    plans: dict[str, ComponentPlan] = {}
    for i, entry in enumerate(spec.components):
        where = f"{source}: components[{i}] ({entry.name!r})"
        if entry.name in plans or entry.name == "fsw":
            raise DeploymentError(f"{where}: component name used twice (or reserved)")
        if not IDENTIFIER.fullmatch(entry.name):
            raise DeploymentError(f"{where}: component names are identifiers (letters, digits, _)")
        try:
            cls = registry.resolve(entry.type)
        except registry.UnknownComponentType as exc:
            raise DeploymentError(f"{where}: {exc}") from exc
        values = dict(entry.params)
        values.update((overrides or {}).get(entry.name, {}))
        try:
            params = load_params(entry.name, cls.params_type, values)
        except ParameterError as exc:
            raise DeploymentError(f"{where}: {exc}") from exc
        group = entry.group or cls.rate_group
        if group not in {g.name for g in groups}:
            raise DeploymentError(f"{where}: unknown rate group {group!r} "
                                  f"(declared: {', '.join(g.name for g in groups)})")
        outputs = {}
        for port_name, port in cls.outputs().items():
            outputs[port_name] = entry.outputs.get(port_name) or port.topic or f"/{entry.name}/{port_name}"
        for port_name, topic in entry.outputs.items():
            if port_name not in outputs:
                raise DeploymentError(f"{where}: outputs.{port_name}: {entry.type} has no output {port_name!r} "
                                      f"(outputs: {', '.join(cls.outputs()) or 'none'})")
            if not _TOPIC.match(topic):
                raise DeploymentError(f"{where}: outputs.{port_name}: bad topic {topic!r}")
        try:
            RestartPolicy(entry.restart.mode, entry.restart.max_restarts, entry.restart.delay_s)
        except ValueError as exc:
            raise DeploymentError(f"{where}: restart: {exc}") from exc
        plans[entry.name] = ComponentPlan(entry, cls, params, group, {}, outputs)
    topics = _published_topics(spec, plans, source)
    _validate_connections(spec, plans, topics, source)
    for plan in plans.values():
        for in_name, in_port in plan.cls.inputs().items():
            if in_port.required and in_name not in plan.inputs:
                raise DeploymentError(f"{source}: component {plan.entry.name!r}: required input {in_name!r} "
                                      f"({in_port.msg_type.__name__}) is not connected")
    _validate_parts(spec, plans, source)
    _validate_wiring(spec, plans, topics, source)
    return Deployment(source, spec, groups, list(plans.values()), overrides=dict(overrides or {}))


def nearest(name: str, known: Iterable[str]) -> str:
    """` (nearest: a, b)` for a misspelt name, or `` when nothing is close."""
    near = difflib.get_close_matches(name, list(known), n=3, cutoff=0.6)
    return f" (nearest: {', '.join(near)})" if near else ""


@dataclass(frozen=True)
class _Source:
    """Who publishes a topic, and with which message type."""

    msg_type: type[Message]
    origin: str


def _published_topics(spec: DeploymentFile, plans: dict[str, ComponentPlan], source: str) -> dict[str, _Source]:
    """Every topic of the deployment: the framework's, each component's outputs and `/tlm/<component>`,
    and the declared externals; one message type per topic."""
    topics = {topic: _Source(t, "the framework") for topic, t in FRAMEWORK_TOPICS.items()}

    def add(topic: str, found: _Source, where: str) -> None:
        known = topics.get(topic)
        if known is not None and known.msg_type is not found.msg_type:
            raise DeploymentError(f"{where}: topic {topic!r} is published as {known.msg_type.__name__} by "
                                  f"{known.origin} and as {found.msg_type.__name__} by {found.origin}")
        topics.setdefault(topic, found)

    for i, (name, plan) in enumerate(plans.items()):
        where = f"{source}: components[{i}] ({name!r})"
        for port_name, port in plan.cls.outputs().items():
            add(plan.outputs[port_name], _Source(port.msg_type, f"{name}.{port_name}"), where)
        if plan.cls.telemetry_channels():
            add(f"/tlm/{name}", _Source(TelemetryFrame, f"the framework (telemetry of {name})"), where)
    for i, ext in enumerate(spec.externals):
        where = f"{source}: externals[{i}] ({ext.topic!r})"
        if not _TOPIC.match(ext.topic):
            raise DeploymentError(f"{where}: topic: bad topic {ext.topic!r}")
        msg_type = _message_type(ext.type, where)
        if ext.topic in topics:
            raise DeploymentError(f"{where}: {ext.topic!r} is published in this deployment by "
                                  f"{topics[ext.topic].origin}: it is not external")
        topics[ext.topic] = _Source(msg_type, f"outside the deployment (externals[{i}])")
    return topics


@functools.cache
def _shipped_message_types() -> dict[str, type[Message]]:
    """Every message type defined in the fsw.msgs package, by class name."""
    found: dict[str, type[Message]] = {}
    for info in pkgutil.iter_modules(fsw.msgs.__path__):
        module = importlib.import_module(f"fsw.msgs.{info.name}")
        for attr, value in vars(module).items():
            if isinstance(value, type) and issubclass(value, Message) and value.__module__ == module.__name__:
                found.setdefault(attr, value)
    return found


def _message_type(name: str, where: str) -> type[Message]:
    """A message type named in an `[[externals]]` entry: a class in fsw.msgs, or `module.Class`."""
    shipped = _shipped_message_types()
    if name in shipped:
        return shipped[name]
    module_name, _, attr = name.replace(":", ".").rpartition(".")
    found: Any = None
    if module_name and attr:
        try:
            found = getattr(importlib.import_module(module_name), attr, None)
        except ImportError:
            found = None
    if not (isinstance(found, type) and issubclass(found, Message)):
        raise DeploymentError(f"{where}: type: {name!r} is not a message type (a class in fsw.msgs such as "
                              f"ImuSample, or module.Class){nearest(attr or name, shipped)}")
    return found


def _validate_wiring(spec: DeploymentFile, plans: dict[str, ComponentPlan], topics: dict[str, _Source],
                     source: str) -> None:
    """Each component's own check of its wiring against the whole graph (Component.check_wiring)."""
    graph = WiringGraph(
        topics={topic: found.msg_type for topic, found in topics.items()},
        telemetry={f"{name}.{attr}": decl.value_type for name, plan in plans.items()
                   for attr, decl in plan.cls.telemetry_channels().items()},
        inputs={name: plan.inputs for name, plan in plans.items()})
    for i, (name, plan) in enumerate(plans.items()):
        errors = plan.cls.check_wiring(name, plan.params, graph)
        if errors:
            raise DeploymentError(f"{source}: components[{i}] ({name!r}): " + "; ".join(errors))


def _validate_settings(spec: DeploymentFile, source: str) -> None:
    """The run-wide settings the file's types cannot state: finite times (TOML has inf), a known bus
    backend and compression, exclude patterns that compile."""
    times = {"duration_s": (spec.duration_s, MAX_DURATION_S),
             "scheduler.base_rate_hz": (spec.scheduler.base_rate_hz, MAX_BASE_RATE_HZ),
             "scheduler.health_period_s": (spec.scheduler.health_period_s, MAX_DURATION_S),
             "recorder.flush_interval_s": (spec.recorder.flush_interval_s, MAX_DURATION_S)}
    for key, (value, most) in times.items():
        if not (math.isfinite(value) and value > 0):
            raise DeploymentError(f"{source}: {key}: must be a finite number > 0, got {value}")
        if value > most:
            raise DeploymentError(f"{source}: {key}: must be at most {most:g}, got {value}")
    if spec.recorder.chunk_size > MAX_CHUNK_SIZE:
        raise DeploymentError(f"{source}: recorder.chunk_size: at most {MAX_CHUNK_SIZE} bytes (chunks are "
                              f"buffered in memory), got {spec.recorder.chunk_size}")
    if spec.bus.backend not in BACKENDS:
        raise DeploymentError(f"{source}: bus.backend: unknown bus backend {spec.bus.backend!r} "
                              f"(known: {', '.join(sorted(BACKENDS))})")
    _validate_security(spec, source)
    recorder = spec.recorder
    if recorder.compression not in RECORDER_COMPRESSIONS:
        raise DeploymentError(f"{source}: recorder.compression: must be one of {', '.join(RECORDER_COMPRESSIONS)}, "
                              f"got {recorder.compression!r}")
    for i, pattern in enumerate(recorder.exclude):
        try:
            re.compile(pattern)
        except re.error as exc:
            raise DeploymentError(f"{source}: recorder.exclude[{i}]: bad pattern {pattern!r}: {exc}") from exc
    try:
        epoch_from_setting(recorder.epoch, realtime=False, wall_start_ns=0)
    except ValueError as exc:
        raise DeploymentError(f"{source}: recorder.epoch: {exc}") from None


def _validate_security(spec: DeploymentFile, source: str) -> None:
    """Secure by default: unsigned commands and fault injection only in a test deployment; the security
    settings consistent with each other."""
    sec, testing = spec.security, spec.scheduler.test_deployment
    if spec.scheduler.allow_fault_injection and not testing:
        raise DeploymentError(f"{source}: scheduler.allow_fault_injection: only a deployment marked for testing "
                              f"(scheduler.test_deployment = true) may allow fault injection; use a test variant "
                              f"(e.g. sil_test.toml, which extends sil.toml)")
    if not sec.require_signed_commands and not testing:
        raise DeploymentError(f"{source}: security.require_signed_commands: a rover accepts only signed ground "
                              f"commands; false is allowed only in a test deployment (scheduler.test_deployment "
                              f"= true)")
    if sec.rover_id and not NAME_PATTERN.fullmatch(sec.rover_id):
        raise DeploymentError(f"{source}: security.rover_id: {sec.rover_id!r} is not 1-64 of [A-Za-z0-9_-]")
    rover = rover_id_of(spec)
    if not NAME_PATTERN.fullmatch(rover):
        raise DeploymentError(f"{source}: bus.options.rover_id: {rover!r} is not 1-64 of [A-Za-z0-9_-] (it is "
                              f"the rover id signed commands name; set security.rover_id)")
    if not sec.require_signed_commands:
        unused = [k for k in ("keys_file", "replay_state_file") if getattr(sec, k)]
        if sec.local_console:
            unused.append("local_console")
        if unused:
            raise DeploymentError(f"{source}: security.{unused[0]}: set, but commands are not signed "
                                  f"(security.require_signed_commands = false)")
    if sec.replay_state_file and not sec.keys_file:
        raise DeploymentError(f"{source}: security.replay_state_file: needs security.keys_file (a run's own key "
                              f"keeps its marks with it)")


def _validate_groups(spec: DeploymentFile, source: str) -> list[RateGroupSpec]:
    base = spec.scheduler.base_rate_hz
    if base <= 0:
        raise DeploymentError(f"{source}: scheduler.base_rate_hz must be > 0, got {base}")
    groups = [RateGroupSpec(g.name, g.rate_hz) for g in spec.rate_groups] or [RateGroupSpec("default", base)]
    seen = set()
    for i, g in enumerate(groups):
        if g.name in seen:
            raise DeploymentError(f"{source}: rate_groups[{i}]: group {g.name!r} declared twice")
        seen.add(g.name)
        ratio = base / g.rate_hz if g.rate_hz > 0 else 0
        if g.rate_hz <= 0 or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise DeploymentError(f"{source}: rate_groups[{i}] ({g.name!r}): {g.rate_hz} Hz does not divide "
                                  f"the base rate {base} Hz")
    return groups


def _validate_connections(spec: DeploymentFile, plans: dict[str, ComponentPlan], topics: dict[str, _Source],
                          source: str) -> None:
    """Each connection resolved to what publishes it (a component's output, the framework or a declared
    external) and type-checked against the input it feeds."""
    for i, conn in enumerate(spec.connections):
        where = f"{source}: connections[{i}] ({conn.src} -> {conn.to})"
        dst_comp, _, dst_port = conn.to.partition(".")
        dst = plans.get(dst_comp)
        if dst is None:
            raise DeploymentError(f"{where}: to: unknown component {dst_comp!r}{nearest(dst_comp, plans)}")
        dst_decl = dst.cls.inputs().get(dst_port)
        if dst_decl is None:
            raise DeploymentError(f"{where}: to: {dst_comp} ({dst.entry.type}) has no input {dst_port!r} "
                                  f"(inputs: {', '.join(dst.cls.inputs()) or 'none'})")
        if conn.src.startswith("/"):
            topic = conn.src
            if not _TOPIC.match(topic):
                raise DeploymentError(f"{where}: from: bad topic {topic!r}")
            found = topics.get(topic)
            if found is None:
                raise DeploymentError(f"{where}: from: nothing in this deployment publishes {topic!r}, and it "
                                      f"is not declared in [[externals]]{nearest(topic, topics)}")
            sender = f"{topic} (from {found.origin})"
        else:
            src_comp, _, src_port = conn.src.partition(".")
            src = plans.get(src_comp)
            if src is None:
                raise DeploymentError(f"{where}: from: unknown component {src_comp!r}{nearest(src_comp, plans)}")
            src_decl = src.cls.outputs().get(src_port)
            if src_decl is None:
                raise DeploymentError(f"{where}: from: {src_comp} ({src.entry.type}) has no output {src_port!r} "
                                      f"(outputs: {', '.join(src.cls.outputs()) or 'none'})")
            topic = src.outputs[src_port]
            found = _Source(src_decl.msg_type, conn.src)
            sender = conn.src
        if not issubclass(found.msg_type, dst_decl.msg_type):
            raise DeploymentError(f"{where}: type mismatch: {sender} sends {found.msg_type.__name__}, "
                                  f"{dst_comp}.{dst_port} takes {dst_decl.msg_type.__name__}")
        connected = dst.inputs.setdefault(dst_port, [])
        if topic in connected:
            raise DeploymentError(f"{where}: connected twice")
        connected.append(topic)


def _validate_parts(spec: DeploymentFile, plans: dict[str, ComponentPlan], source: str) -> None:
    """Parts of a split deployment: identifier names (they name processes, bus nodes and output folders),
    each component in exactly one part, and exactly one clock leader, which steps components."""
    placed: dict[str, str] = {}
    names: set[str] = set()
    for i, part in enumerate(spec.parts):
        where = f"{source}: parts[{i}] ({part.name!r})"
        if not IDENTIFIER.fullmatch(part.name):
            raise DeploymentError(f"{where}: name: part names are identifiers (letters, digits, _): they name "
                                  f"processes and output folders, got {part.name!r}")
        if part.name in names:
            raise DeploymentError(f"{where}: name: part {part.name!r} declared twice")
        names.add(part.name)
        for name in part.components:
            if name not in plans:
                raise DeploymentError(f"{where}: unknown component {name!r}{nearest(name, plans)}")
            if name in placed:
                raise DeploymentError(f"{where}: component {name!r} already in part {placed[name]!r}")
            placed[name] = part.name
    if not spec.parts:
        return
    leaders = [p for p in spec.parts if p.clock_leader]
    if len(leaders) > 1:
        raise DeploymentError(f"{source}: parts: more than one clock_leader ({', '.join(p.name for p in leaders)})")
    if not leaders:
        raise DeploymentError(f"{source}: parts: no part is the clock_leader (set clock_leader = true on the "
                              f"part that leads the lock-step clock, e.g. the simulator's)")
    if not leaders[0].components:
        raise DeploymentError(f"{source}: parts: the clock_leader {leaders[0].name!r} runs no components (a "
                              f"part without components only records; the leader steps the clock)")
    unplaced = [name for name in plans if name not in placed]
    if unplaced:
        raise DeploymentError(f"{source}: parts: components in no part, which no process would run: "
                              f"{', '.join(unplaced)}")

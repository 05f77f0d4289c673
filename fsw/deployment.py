"""Deployment files: which components run, in which rate groups, with which parameters and connections.

A TOML file is decoded into typed specs and checked completely before anything starts: an unknown
component, a type mismatch on a connection, an unconnected required input or a bad parameter is an
error naming the file and the entry (`fsw check FILE`).

A file may `extends = "other.toml"` (a path relative to it): it is that file with its own top-level
keys in place of the other's, and its `[params.<component>]` tables merged over the parameters of the
components it inherits, so a variant (a split over processes, another CAN interface) states only
what differs. What runs, and what a run records, is the merged deployment.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import msgspec
import tomli_w

from bus import BACKENDS
from fsw import registry
from fsw.component import Component
from fsw.params import ParameterError, Params, load_params
from fsw.scheduler import RateGroupSpec, RestartPolicy


class DeploymentError(ValueError):
    """A deployment file was refused; the message names the file and the entry."""


RECORDER_COMPRESSIONS = ("lz4", "zstd", "none")
"""What `recorder.compression` may be (the MCAP chunk compressions the recorder writes)."""

Positive = Annotated[float, msgspec.Meta(gt=0)]
PositiveInt = Annotated[int, msgspec.Meta(gt=0)]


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


class ConnectionEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True, rename={"src": "from"}):
    src: str
    to: str


class SchedulerEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    base_rate_hz: Positive = 100.0
    health_period_s: Positive = 1.0
    allow_fault_injection: bool = False


class BusEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    backend: str = "inprocess"
    options: dict[str, Any] = {}


class RecorderEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    enabled: bool = True
    compression: str = "lz4"
    chunk_size: PositiveInt = 1 << 20
    flush_interval_s: Positive = 1.0
    exclude: list[str] = []


class SecurityEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    require_signed_commands: bool = False
    keys_file: str = ""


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

    def build(self) -> Component:
        return self.cls(self.entry.name, self.params)

    @property
    def restart(self) -> RestartPolicy:
        r = self.entry.restart
        return RestartPolicy(r.mode, r.max_restarts, r.delay_s)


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
    if not isinstance(name, str) or not name:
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
    _validate_settings(spec, source)
    groups = _validate_groups(spec, source)
    plans: dict[str, ComponentPlan] = {}
    for i, entry in enumerate(spec.components):
        where = f"{source}: components[{i}] ({entry.name!r})"
        if entry.name in plans or entry.name == "fsw":
            raise DeploymentError(f"{where}: component name used twice (or reserved)")
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", entry.name):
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
    _validate_connections(spec, plans, source)
    for plan in plans.values():
        for in_name, in_port in plan.cls.inputs().items():
            if in_port.required and in_name not in plan.inputs:
                raise DeploymentError(f"{source}: component {plan.entry.name!r}: required input {in_name!r} "
                                      f"({in_port.msg_type.__name__}) is not connected")
    _validate_parts(spec, plans, source)
    return Deployment(source, spec, groups, list(plans.values()), overrides=dict(overrides or {}))


def _validate_settings(spec: DeploymentFile, source: str) -> None:
    """The run-wide settings the file's types cannot state: finite times (TOML has inf), a known bus
    backend and compression, exclude patterns that compile."""
    times = {"duration_s": spec.duration_s, "scheduler.base_rate_hz": spec.scheduler.base_rate_hz,
             "scheduler.health_period_s": spec.scheduler.health_period_s,
             "recorder.flush_interval_s": spec.recorder.flush_interval_s}
    for key, value in times.items():
        if not (math.isfinite(value) and value > 0):
            raise DeploymentError(f"{source}: {key}: must be a finite number > 0, got {value}")
    if spec.bus.backend not in BACKENDS:
        raise DeploymentError(f"{source}: bus.backend: unknown bus backend {spec.bus.backend!r} "
                              f"(known: {', '.join(sorted(BACKENDS))})")
    recorder = spec.recorder
    if recorder.compression not in RECORDER_COMPRESSIONS:
        raise DeploymentError(f"{source}: recorder.compression: must be one of {', '.join(RECORDER_COMPRESSIONS)}, "
                              f"got {recorder.compression!r}")
    for i, pattern in enumerate(recorder.exclude):
        try:
            re.compile(pattern)
        except re.error as exc:
            raise DeploymentError(f"{source}: recorder.exclude[{i}]: bad pattern {pattern!r}: {exc}") from exc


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


def _validate_connections(spec: DeploymentFile, plans: dict[str, ComponentPlan], source: str) -> None:
    for i, conn in enumerate(spec.connections):
        where = f"{source}: connections[{i}] ({conn.src} -> {conn.to})"
        dst_comp, _, dst_port = conn.to.partition(".")
        dst = plans.get(dst_comp)
        if dst is None:
            raise DeploymentError(f"{where}: unknown component {dst_comp!r}")
        dst_decl = dst.cls.inputs().get(dst_port)
        if dst_decl is None:
            raise DeploymentError(f"{where}: {dst_comp} ({dst.entry.type}) has no input {dst_port!r} "
                                  f"(inputs: {', '.join(dst.cls.inputs()) or 'none'})")
        if conn.src.startswith("/"):
            if not _TOPIC.match(conn.src):
                raise DeploymentError(f"{where}: bad topic {conn.src!r}")
            topic = conn.src
        else:
            src_comp, _, src_port = conn.src.partition(".")
            src = plans.get(src_comp)
            if src is None:
                raise DeploymentError(f"{where}: unknown component {src_comp!r}")
            src_decl = src.cls.outputs().get(src_port)
            if src_decl is None:
                raise DeploymentError(f"{where}: {src_comp} ({src.entry.type}) has no output {src_port!r} "
                                      f"(outputs: {', '.join(src.cls.outputs()) or 'none'})")
            if not issubclass(src_decl.msg_type, dst_decl.msg_type):
                raise DeploymentError(f"{where}: type mismatch: {src_comp}.{src_port} sends "
                                      f"{src_decl.msg_type.__name__}, {dst_comp}.{dst_port} takes "
                                      f"{dst_decl.msg_type.__name__}")
            topic = src.outputs[src_port]
        topics = dst.inputs.setdefault(dst_port, [])
        if topic in topics:
            raise DeploymentError(f"{where}: connected twice")
        topics.append(topic)


def _validate_parts(spec: DeploymentFile, plans: dict[str, ComponentPlan], source: str) -> None:
    placed: dict[str, str] = {}
    for i, part in enumerate(spec.parts):
        for name in part.components:
            if name not in plans:
                raise DeploymentError(f"{source}: parts[{i}] ({part.name!r}): unknown component {name!r}")
            if name in placed:
                raise DeploymentError(f"{source}: parts[{i}] ({part.name!r}): component {name!r} already in "
                                      f"part {placed[name]!r}")
            placed[name] = part.name
    leaders = [p.name for p in spec.parts if p.clock_leader]
    if len(leaders) > 1:
        raise DeploymentError(f"{source}: parts: more than one clock_leader ({', '.join(leaders)})")

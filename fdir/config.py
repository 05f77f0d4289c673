"""FDIR tables in TOML: limits, watchpoints, actionpoints and health, validated completely at load.

Every problem is refused with an error naming the file and the entry, e.g.
`default.toml: actionpoints[3] ('tilt_stop'): expression: unknown watchpoint 'tilt_hgih'`.

Checked: TOML and field types, duplicate names, comparisons, persistence, NaN and out-of-range
thresholds, unknown limits, expression syntax and unknown watchpoint names, responses, states, and —
when the deployed components' telemetry declarations are given (`declared_channels`) — unknown
channels (with the nearest declared names) and thresholds whose type does not fit the channel. Without
them, channels cannot be checked: they are allowed and listed in `FdirTable.unchecked_channels`.
A deployment checks them when it is loaded (`wiring_errors`, called by FdirManager.check_wiring), and
that every channel's `/tlm/<component>` topic reaches FDIR.

Besides the table's own entries, every table gets the built-in health watchpoints and actionpoints
(names `health_*`, reserved) configured by its `[health]` section; see `fdir/tables/README.md`.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec

from fdir.actionpoints import GROUND, ActionpointSpec, ApState
from fdir.expressions import names
from fdir.health import HEALTH_CHANNELS, HealthConfig
from fdir.responses import Response
from fdir.watchpoints import Threshold, WatchpointSpec, threshold_kind
from fsw.component import Component

TABLES_DIR = Path(__file__).parent / "tables"
RESERVED_PREFIX = "health_"
RESERVED_TEXT = f"names starting with {RESERVED_PREFIX!r} are reserved for built-in health"


class FdirTableError(ValueError):
    """An FDIR table was refused; the message names the file and the entry."""


@dataclass(frozen=True)
class ChannelInfo:
    """What is known of a telemetry channel: its value type and, if declared, its range."""

    value_type: type
    minimum: float | None = None
    maximum: float | None = None


class WatchpointEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    name: str
    channel: str
    op: str
    threshold: float | int | bool | str | None = None
    limit: str | None = None
    persistence: int = 1
    stale_after_s: float | None = None
    description: str = ""


class ActionpointEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    name: str
    expression: str
    fault_kind: str
    response: str
    clear: str = GROUND
    state: str = "active"
    stale_is: str = "unknown"
    error_is: str = "unknown"
    hold_s: float = 0.0
    description: str = ""


class HealthResponsesEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Response of each built-in health actionpoint ("none" leaves it out)."""

    heartbeat_warn: str = "warn"
    heartbeat_fatal: str = "stop"
    component_failed: str = "warn"
    critical_failed: str = "safe_mode"
    overrun: str = "warn"


class HealthEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    enabled: bool = True
    warn_reports: int = 3
    fatal_reports: int = 6
    critical: list[str] = []
    ignore: list[str] = []
    overrun_reports: int = 3
    responses: HealthResponsesEntry = HealthResponsesEntry()


class TableFile(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    name: str = ""
    description: str = ""
    limits: dict[str, float] = {}
    health: HealthEntry = HealthEntry()
    watchpoints: list[dict[str, Any]] = []
    actionpoints: list[dict[str, Any]] = []


@dataclass(frozen=True)
class FdirTable:
    """A validated table: the specs to run, and what could not be checked."""

    source: str
    name: str
    limits: dict[str, float]
    watchpoints: tuple[WatchpointSpec, ...]
    actionpoints: tuple[ActionpointSpec, ...]
    health: HealthConfig | None
    unchecked_channels: tuple[str, ...]
    unused_watchpoints: tuple[str, ...]

    def channels(self) -> set[str]:
        """Every telemetry channel the table binds to (the `fsw.*` health channels included)."""
        return {w.channel for w in self.watchpoints}


def declared_channels(components: Mapping[str, type[Component]]) -> dict[str, ChannelInfo]:
    """`{component}.{attr}` -> ChannelInfo for deployed components (instance name -> class)."""
    found: dict[str, ChannelInfo] = {}
    for instance, cls in components.items():
        for attr, decl in cls.telemetry_channels().items():
            found[f"{instance}.{attr}"] = ChannelInfo(decl.value_type)
    return found


def wiring_errors(table: str | Path, *, self_name: str, telemetry: Mapping[str, type],
                  telemetry_topics: Iterable[str], health_topics: Iterable[str],
                  limits: Mapping[str, float] | None = None, states: Mapping[str, str] | None = None) -> list[str]:
    """What is wrong with an FDIR manager named `self_name` in a deployment: its table does not load,
    a channel is not declared by a deployed component (or has another type than the threshold), a
    channel is FDIR's own (it ignores its own frames), a channel's `/tlm/<component>` topic is not among
    `telemetry_topics` (connected to its telemetry input), or the health checks lack `/fsw/health` among
    `health_topics`. `telemetry`: channel -> value type of every deployed component."""
    try:
        unchecked = load(table, limits=limits, states=states)
    except FdirTableError as exc:
        return [f"FDIR table: {exc}"]
    own = sorted(c for c in unchecked.channels() if c.startswith(f"{self_name}."))
    if own:
        return [f"FDIR table {unchecked.source}: channels {', '.join(own)} are FDIR's own telemetry, which it "
                f"does not monitor"]
    declared = {c: ChannelInfo(t) for c, t in telemetry.items() if not c.startswith(f"{self_name}.")}
    try:
        checked = load(table, channels=declared, limits=limits, states=states)
    except FdirTableError as exc:
        return [f"FDIR table: {exc}"]
    connected = set(telemetry_topics)
    missing: dict[str, list[str]] = {}
    for w in checked.watchpoints:
        if w.channel not in HEALTH_CHANNELS and f"/tlm/{w.channel.partition('.')[0]}" not in connected:
            missing.setdefault(f"/tlm/{w.channel.partition('.')[0]}", []).append(w.channel)
    errors = [f"FDIR table {checked.source}: channels {', '.join(sorted(set(chs)))}: {topic} is not connected "
              f"to {self_name}.telemetry, so they are never seen" for topic, chs in missing.items()]
    uses_health = any(w.channel in HEALTH_CHANNELS for w in checked.watchpoints)
    if uses_health and "/fsw/health" not in set(health_topics):
        errors.append(f"FDIR table {checked.source}: its health checks need /fsw/health connected to "
                      f"{self_name}.health")
    return errors


def table_path(name_or_path: str | Path) -> Path:
    """A shipped table by name (`default` -> fdir/tables/default.toml), or a file path as given."""
    text = str(name_or_path)
    if "/" not in text and not text.endswith(".toml"):
        return TABLES_DIR / f"{text}.toml"
    return Path(text)


def load(name_or_path: str | Path, *, channels: Mapping[str, ChannelInfo] | Iterable[str] | None = None,
         limits: Mapping[str, float] | None = None, states: Mapping[str, str] | None = None) -> FdirTable:
    """Read and validate a table file (see `loads`)."""
    path = table_path(name_or_path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise FdirTableError(f"{path}: cannot read FDIR table: {exc.strerror}") from exc
    return loads(raw, source=path.name, channels=channels, limits=limits, states=states)


def loads(text: bytes | str, *, source: str = "<fdir table>",
          channels: Mapping[str, ChannelInfo] | Iterable[str] | None = None,
          limits: Mapping[str, float] | None = None, states: Mapping[str, str] | None = None) -> FdirTable:
    """Decode and validate table TOML. `channels`: the declared telemetry channels (names, or names
    -> ChannelInfo) when a deployment is known; `limits`: overrides of the table's `[limits]`;
    `states`: initial state overrides, actionpoint name -> active/passive/disabled."""
    try:
        spec = _decode(text.encode() if isinstance(text, str) else bytes(text))
    except msgspec.ValidationError as exc:
        raise FdirTableError(f"{source}: {exc}") from exc
    except msgspec.DecodeError as exc:
        raise FdirTableError(f"{source}: not valid TOML: {exc}") from exc
    return _Validator(source, spec, _channel_map(channels), limits or {}, states or {}).table()


@functools.lru_cache(maxsize=16)
def _decode(text: bytes) -> TableFile:
    """The decoded table file, kept for the same text: a deployment load checks each FDIR manager's
    table (twice), and parsing TOML is most of that cost. The validator only reads it."""
    return msgspec.toml.decode(text, type=TableFile)


def _channel_map(channels: Mapping[str, ChannelInfo] | Iterable[str] | None) -> dict[str, ChannelInfo] | None:
    if channels is None:
        return None
    if isinstance(channels, Mapping):
        return dict(channels)
    return {name: ChannelInfo(object) for name in channels}


def _kind_of_type(value_type: type) -> str | None:
    if value_type is bool:
        return "bool"
    if value_type in (int, float):
        return "number"
    if value_type is str:
        return "str"
    return None


class _Validator:
    def __init__(self, source: str, spec: TableFile, channels: dict[str, ChannelInfo] | None,
                 overrides: Mapping[str, float], states: Mapping[str, str]) -> None:
        self.source = source
        self.spec = spec
        self.channels = channels
        self.limits = self._limits(overrides)
        self.states = states

    def fail(self, where: str, detail: str) -> FdirTableError:
        return FdirTableError(f"{self.source}: {where}: {detail}")

    def _limits(self, overrides: Mapping[str, float]) -> dict[str, float]:
        limits = dict(self.spec.limits)
        for name, value in limits.items():
            if math.isnan(value):
                raise self.fail(f"limits.{name}", "NaN is not a limit")
        for name, value in overrides.items():
            if name not in limits:
                known = ", ".join(sorted(limits)) or "none"
                raise self.fail(f"limits.{name}", f"override of an unknown limit (limits: {known})")
            if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
                raise self.fail(f"limits.{name}", f"override {value!r} is not a number")
            limits[name] = float(value)
        return limits

    def table(self) -> FdirTable:
        health = self._health()
        watchpoints = [self._watchpoint(i, raw) for i, raw in enumerate(self.spec.watchpoints)]
        watchpoints += _builtin_watchpoints(health) if health else []
        self._unique("watchpoints", [w.name for w in watchpoints])
        known = {w.name for w in watchpoints}
        actionpoints = [self._actionpoint(i, raw, known) for i, raw in enumerate(self.spec.actionpoints)]
        actionpoints += _builtin_actionpoints(self.source, self.spec.health.responses) if health else []
        self._unique("actionpoints", [a.name for a in actionpoints])
        actionpoints = self._apply_states(actionpoints)
        used = set().union(*(a.watchpoints() for a in actionpoints)) if actionpoints else set()
        unchecked = sorted({w.channel for w in watchpoints if w.channel not in HEALTH_CHANNELS}
                           if self.channels is None else set())
        unused = tuple(w.name for w in watchpoints if w.name not in used)
        return FdirTable(self.source, self.spec.name, self.limits, tuple(watchpoints), tuple(actionpoints),
                         health, tuple(unchecked), unused)

    def _apply_states(self, actionpoints: list[ActionpointSpec]) -> list[ActionpointSpec]:
        by_name = {a.name: a for a in actionpoints}
        for name, text in self.states.items():
            if name not in by_name:
                raise self.fail(f"states.{name}",
                                f"no actionpoint {name!r} (actionpoints: {', '.join(by_name)})")
            try:
                by_name[name] = dataclasses.replace(by_name[name], state=ApState.parse(text))
            except ValueError as exc:
                raise self.fail(f"states.{name}", str(exc)) from None
        return list(by_name.values())

    def _unique(self, section: str, entries: list[str]) -> None:
        seen: set[str] = set()
        for i, name in enumerate(entries):
            if name in seen:
                raise self.fail(f"{section}[{i}] ({name!r})", f"duplicate name {name!r}")
            seen.add(name)

    def _health(self) -> HealthConfig | None:
        h = self.spec.health
        if not h.enabled:
            return None
        try:
            return HealthConfig(warn_reports=h.warn_reports, fatal_reports=h.fatal_reports,
                                critical=tuple(h.critical), ignore=tuple(h.ignore),
                                overrun_reports=h.overrun_reports)
        except ValueError as exc:
            raise self.fail("health", str(exc)) from None

    def _watchpoint(self, i: int, raw: dict[str, Any]) -> WatchpointSpec:
        where = f"watchpoints[{i}] ({raw.get('name', '?')!r})"
        try:
            entry = msgspec.convert(raw, WatchpointEntry)
        except msgspec.ValidationError as exc:
            raise self.fail(where, str(exc)) from None
        if entry.name.startswith(RESERVED_PREFIX):
            raise self.fail(where, RESERVED_TEXT)
        threshold = self._threshold(where, entry)
        try:
            spec = WatchpointSpec(name=entry.name, channel=entry.channel, op=entry.op, threshold=threshold,
                                  persistence=entry.persistence, stale_after_s=entry.stale_after_s,
                                  description=entry.description)
        except ValueError as exc:
            raise self.fail(where, str(exc)) from None
        self._check_channel(where, spec)
        return spec

    def _threshold(self, where: str, entry: WatchpointEntry) -> Threshold:
        if (entry.threshold is None) == (entry.limit is None):
            raise self.fail(where, "give exactly one of 'threshold' (a value) or 'limit' "
                                   "(a name in [limits])")
        if entry.limit is not None:
            if entry.limit not in self.limits:
                known = ", ".join(sorted(self.limits)) or "none"
                raise self.fail(where, f"limit {entry.limit!r} is not in [limits] (limits: {known})")
            return self.limits[entry.limit]
        assert entry.threshold is not None
        return entry.threshold

    def _check_channel(self, where: str, spec: WatchpointSpec) -> None:
        info = HEALTH_CHANNELS.get(spec.channel)
        if info is not None:
            known: ChannelInfo | None = ChannelInfo(info)
        elif spec.channel.startswith("fsw."):
            raise self.fail(where, f"channel {spec.channel!r}: unknown health channel "
                                   f"(health channels: {', '.join(HEALTH_CHANNELS)})")
        elif self.channels is None:
            return
        else:
            known = self.channels.get(spec.channel)
            if known is None:
                component = spec.channel.partition(".")[0]
                same = sorted(c for c in self.channels if c.startswith(component + "."))
                near = difflib.get_close_matches(spec.channel, list(self.channels), n=3, cutoff=0.6)
                hint = f"{component} declares: {', '.join(same)}" if same else \
                    f"no deployed component {component!r} declares telemetry"
                hint += f"; nearest: {', '.join(near)}" if near else ""
                raise self.fail(where, f"channel {spec.channel!r} is not declared ({hint})")
        assert known is not None
        want = _kind_of_type(known.value_type)
        have = threshold_kind(spec.threshold)
        if want is not None and want != have:
            raise self.fail(where, f"threshold {spec.threshold!r} ({have}) cannot be compared with channel "
                                   f"{spec.channel!r} of type {known.value_type.__name__}")
        if have == "number":
            value = float(spec.threshold)
            below = known.minimum is not None and value < known.minimum
            above = known.maximum is not None and value > known.maximum
            if below or above:
                raise self.fail(where, f"threshold {value} is outside {spec.channel}'s declared range "
                                       f"[{known.minimum}, {known.maximum}]")

    def _actionpoint(self, i: int, raw: dict[str, Any], known: set[str]) -> ActionpointSpec:
        where = f"actionpoints[{i}] ({raw.get('name', '?')!r})"
        try:
            entry = msgspec.convert(raw, ActionpointEntry)
        except msgspec.ValidationError as exc:
            raise self.fail(where, str(exc)) from None
        if entry.name.startswith(RESERVED_PREFIX):
            raise self.fail(where, RESERVED_TEXT)
        try:
            spec = ActionpointSpec(name=entry.name, expression=entry.expression, fault_kind=entry.fault_kind,
                                   response=Response.parse(entry.response), clear=entry.clear,
                                   state=ApState.parse(entry.state), stale_is=entry.stale_is,
                                   error_is=entry.error_is, hold_s=entry.hold_s,
                                   description=entry.description)
        except ValueError as exc:
            raise self.fail(where, str(exc)) from None
        for label, expr in (("expression", spec.trip_expr), ("clear", spec.clear_expr)):
            if expr is None:
                continue
            unknown = sorted(names(expr) - known)
            if unknown:
                raise self.fail(where, f"{label}: unknown watchpoint {unknown[0]!r} in "
                                       f"{getattr(spec, label)!r} (watchpoints: {', '.join(sorted(known))})")
        return spec


def _builtin_watchpoints(health: HealthConfig) -> list[WatchpointSpec]:
    return [
        WatchpointSpec(name="health_heartbeat_warn", channel="fsw.missed_reports_max", op=">=",
                       threshold=health.warn_reports, description="a component missed warn_reports reports"),
        WatchpointSpec(name="health_heartbeat_fatal", channel="fsw.missed_reports_max", op=">=",
                       threshold=health.fatal_reports,
                       description="a component missed fatal_reports reports"),
        WatchpointSpec(name="health_component_failed", channel="fsw.failed_components", op=">", threshold=0,
                       description="a monitored component is FAILED"),
        WatchpointSpec(name="health_critical_failed", channel="fsw.critical_failed", op=">", threshold=0,
                       description="a critical component is FAILED or dead"),
        WatchpointSpec(name="health_overrun", channel="fsw.new_overruns", op=">", threshold=0,
                       persistence=health.overrun_reports,
                       description="rate-group overruns in overrun_reports health reports in a row"),
    ]


def _builtin_actionpoints(source: str, responses: HealthResponsesEntry) -> list[ActionpointSpec]:
    table = [
        ("heartbeat_warn", "health_heartbeat_warn", "component_hang", "not health_heartbeat_warn"),
        ("heartbeat_fatal", "health_heartbeat_fatal", "component_hang", GROUND),
        ("component_failed", "health_component_failed", "component_failure", "not health_component_failed"),
        ("critical_failed", "health_critical_failed", "component_failure", GROUND),
        ("overrun", "health_overrun", "rate_group_overrun", "not health_overrun"),
    ]
    specs = []
    for key, watchpoint, fault_kind, clear in table:
        text = getattr(responses, key)
        if text.strip().lower() == "none":
            continue
        try:
            response = Response.parse(text)
        except ValueError as exc:
            raise FdirTableError(f"{source}: health.responses.{key}: {exc} (or 'none')") from None
        specs.append(ActionpointSpec(name=f"health_{key}", expression=watchpoint, fault_kind=fault_kind,
                                     response=response, clear=clear,
                                     description=f"built-in health check ({key})"))
    return specs

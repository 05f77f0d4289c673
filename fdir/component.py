"""FdirManager: table-driven fault detection, isolation and recovery as a flight component.

Each step it takes every telemetry frame, health report and event queued since the last step,
evaluates the table and acts at once, so a breaching sample published earlier in the same control
cycle is answered in that cycle: `/fdir/detections` on every trip and clear, `/fsw/stops` when the
winning response escalates to hold/stop/safe_mode, and `/fdir/response` (the winning response, its
cause, the active set, the navigation to use) every step, for guidance to obey. Rate group: ctrl.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated

import msgspec

from fdir import config
from fdir.actionpoints import ApState
from fdir.engine import FdirEngine, UnknownName
from fdir.health import HealthNotice
from fdir.responses import Decision, DecisionKind, Response
from fsw.component import CommandRefused, Component, Input, Output, Overflow, Telemetry, command
from fsw.context import StepContext
from fsw.messages import Message
from fsw.msgs.core import Event, HealthReport, Severity, TelemetryFrame
from fsw.msgs.fdir import ActiveResponseInfo, FdirResponse
from fsw.msgs.foxglove import Time
from fsw.msgs.mission import FaultDetection, StopCommanded
from fsw.params import RESTART_ONLY, Params

if TYPE_CHECKING:
    from fsw.deployment import WiringGraph


class FdirParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """`table`: a shipped table name (fdir/tables/<name>.toml) or a file path; `limits`: overrides of
    the table's [limits] (e.g. `{ max_tilt_deg = 30.0 }`); `states`: initial actionpoint states
    (e.g. `{ can_stop = "passive" }` while the CAN gateway is not deployed). All three are restart-only:
    the engine is built from them, and rebuilding it at run time would drop its latched responses
    (change actionpoint states at run time with SET_STATE)."""

    table: Annotated[str, RESTART_ONLY] = "default"
    limits: Annotated[dict[str, float], RESTART_ONLY] = {}
    states: Annotated[dict[str, str], RESTART_ONLY] = {}


class ClearArgs(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """An actionpoint name, a response (`stop` clears every active stop) or `all`."""

    name: str


class SetStateArgs(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    actionpoint: str
    state: str


_NOTICE_SEVERITY = {
    "heartbeat_warn": Severity.WARNING_HI,
    "heartbeat_fatal": Severity.FATAL,
    "failed": Severity.WARNING_HI,
    "restarted": Severity.WARNING_LO,
    "recovered": Severity.ACTIVITY_HI,
}

_DECISION_SEVERITY = {
    DecisionKind.TRIP: Severity.WARNING_HI,
    DecisionKind.PASSIVE_TRIP: Severity.WARNING_LO,
    DecisionKind.ACT: Severity.WARNING_HI,
    DecisionKind.CLEAR: Severity.ACTIVITY_HI,
    DecisionKind.ESCALATE: Severity.WARNING_HI,
    DecisionKind.DEESCALATE: Severity.ACTIVITY_HI,
}


class FdirManager(Component):
    """Watchpoints, actionpoints, health and prioritised responses from a TOML table. Rate group: ctrl."""

    rate_group = "ctrl"
    params_type = FdirParams
    critical = True

    telemetry = Input(TelemetryFrame, depth=4096, overflow=Overflow.KEEP_ALL, required=False,
                      doc="fan-in of the /tlm/<component> topics the table binds to")
    health = Input(HealthReport, depth=16, overflow=Overflow.KEEP_ALL, required=False, doc="/fsw/health")
    events = Input(Event, depth=1024, overflow=Overflow.KEEP_ALL, required=False, doc="/fsw/events")

    detections = Output(FaultDetection, topic="/fdir/detections")
    response = Output(FdirResponse, topic="/fdir/response")
    stops = Output(StopCommanded, topic="/fsw/stops")

    active_response = Telemetry(str, doc="winning response: none, warn, degrade, hold, stop, safe_mode")
    response_level = Telemetry(int, doc="winning response as a number, 0 (none) to 5 (safe_mode)")
    trips = Telemetry(int, doc="actionpoint trips since start or RESET_STATS")
    active_count = Telemetry(int, doc="number of latched responses")

    @classmethod
    def files_read(cls, params: Params) -> list[tuple[str, str, bytes]]:
        """The FDIR table this manager loads, shipped by name or given as a path."""
        assert isinstance(params, FdirParams)
        path = config.table_path(params.table)
        try:
            return [(f"fdir/{path.name}", "application/toml", path.read_bytes())]
        except OSError:
            return []

    @classmethod
    def check_wiring(cls, name: str, params: Params, graph: WiringGraph) -> list[str]:
        """The table loads, and every channel it names is declared telemetry of a deployed component
        (with a type its threshold fits) whose `/tlm/<component>` reaches this manager."""
        assert isinstance(params, FdirParams)
        return config.wiring_errors(params.table, self_name=name, telemetry=graph.telemetry,
                                    telemetry_topics=graph.connected(name, "telemetry"),
                                    health_topics=graph.connected(name, "health"),
                                    limits=params.limits, states=params.states)

    def __init__(self, name: str, params: Params) -> None:
        super().__init__(name, params)
        assert isinstance(params, FdirParams)
        self.table = config.load(params.table, limits=params.limits, states=params.states)
        self.engine = FdirEngine(self.table, self_name=name)
        self._changed = True

    def setup(self, ctx: StepContext) -> None:
        self.engine = FdirEngine(self.table, self_name=self.name, start_s=ctx.t)
        channels = sorted({w.channel for w in self.table.watchpoints})
        ctx.event(Severity.ACTIVITY_LO, "fdir_table_loaded",
                  f"FDIR table {self.table.source!r}: {len(self.table.watchpoints)} watchpoints on "
                  f"{len(channels)} channels, {len(self.table.actionpoints)} actionpoints (a deployment "
                  f"resolves every channel against its components' telemetry when it loads)", channels=channels)
        if not ctx.connected(self.telemetry):
            ctx.event(Severity.WARNING_LO, "fdir_no_telemetry",
                      "no telemetry connected: only health is monitored")

    def step(self, ctx: StepContext) -> None:
        self._take_inputs(ctx)
        self._act(ctx, self.engine.evaluate(ctx.t))
        self._publish_status(ctx)

    def _take_inputs(self, ctx: StepContext) -> None:
        health: list[Message] = [*ctx.new(self.events), *ctx.new(self.health)]
        health.sort(key=lambda m: (m.header.stamp_ns, isinstance(m, HealthReport)))
        for msg in health:
            if isinstance(msg, HealthReport):
                notices = self.engine.take_health(msg)
            elif isinstance(msg, Event) and msg.header.source != self.name:
                notices = self.engine.take_event(msg)
            else:
                continue
            self._report_notices(ctx, notices)
        for frame in ctx.new(self.telemetry):
            if frame.component != self.name:
                self.engine.take_frame(frame.component, frame.values, frame.header.stamp_ns * 1e-9)

    def _report_notices(self, ctx: StepContext, notices: list[HealthNotice]) -> None:
        for notice in notices:
            ctx.event(_NOTICE_SEVERITY.get(notice.kind, Severity.WARNING_LO), f"health_{notice.kind}",
                      notice.text, component=notice.component)

    def _act(self, ctx: StepContext, decisions: list[Decision]) -> None:
        """Every decision becomes an event; trips and clears a FaultDetection; escalations to a
        response that stops the rover a StopCommanded."""
        for d in decisions:
            self._changed = True
            ctx.event(self._severity(d), f"fdir_{d.kind}", self._describe(d), actionpoint=d.actionpoint,
                      fault_kind=d.fault_kind, response=d.response.label, previous=d.previous.label,
                      by=d.by, cause=d.cause)
            if d.kind in (DecisionKind.TRIP, DecisionKind.PASSIVE_TRIP, DecisionKind.CLEAR):
                passive = d.kind is DecisionKind.PASSIVE_TRIP
                ctx.emit(self.detections, FaultDetection(
                    timestamp=Time.from_ns(ctx.time_ns), monitor=d.actionpoint, fault_kind=d.fault_kind,
                    response="none" if passive else d.response.label, cause=d.cause,
                    active=d.kind is not DecisionKind.CLEAR))
            if d.kind is DecisionKind.ESCALATE and d.response.stops_rover:
                ctx.emit(self.stops, StopCommanded(
                    timestamp=Time.from_ns(ctx.time_ns), source=self.name, kind=d.fault_kind,
                    reason=f"{d.response.label} by {d.actionpoint} ({d.fault_kind}): {d.cause}"))

    @staticmethod
    def _severity(d: Decision) -> Severity:
        if d.kind is DecisionKind.ESCALATE and d.response is Response.SAFE_MODE:
            return Severity.FATAL
        return _DECISION_SEVERITY[d.kind]

    @staticmethod
    def _describe(d: Decision) -> str:
        if d.kind is DecisionKind.TRIP:
            return f"{d.actionpoint} tripped ({d.fault_kind}) -> {d.response.label}: {d.cause}"
        if d.kind is DecisionKind.PASSIVE_TRIP:
            return f"{d.actionpoint} tripped ({d.fault_kind}), {d.cause}"
        if d.kind is DecisionKind.ACT:
            return f"{d.actionpoint}: {d.previous.label} -> {d.response.label} ({d.cause})"
        if d.kind is DecisionKind.CLEAR:
            return f"{d.actionpoint} cleared by {d.by} ({d.fault_kind}, was {d.previous.label}): {d.cause}"
        return (f"response {d.previous.label} -> {d.response.label}"
                + (f" (winner {d.actionpoint}: {d.cause})" if d.actionpoint else ""))

    def _publish_status(self, ctx: StepContext) -> None:
        winner = self.engine.responses.winner()
        active = list(self.engine.responses.active.values())
        level = winner.effective if winner else Response.NONE
        ctx.emit(self.response, FdirResponse(
            timestamp=Time.from_ns(ctx.time_ns), response=level.label, level=int(level),
            actionpoint=winner.actionpoint if winner else "", fault_kind=winner.fault_kind if winner else "",
            cause=winner.cause if winner else "", stop_requested=level.stops_rover,
            navigation=self.engine.navigation,
            active=[ActiveResponseInfo(actionpoint=e.actionpoint, fault_kind=e.fault_kind,
                                       response=e.effective.label, target=e.target.label,
                                       since_s=e.tripped_s, cause=e.cause) for e in active],
            changed=self._changed))
        self._changed = False
        ctx.tlm(self.active_response, level.label)
        ctx.tlm(self.response_level, int(level))
        ctx.tlm(self.trips, self.engine.trips)
        ctx.tlm(self.active_count, len(active))

    # -- commands --------------------------------------------------------------------------------------

    @command("CLEAR", ClearArgs)
    def clear(self, ctx: StepContext, args: ClearArgs) -> str:
        try:
            decisions = self.engine.clear(args.name, ctx.t)
        except UnknownName as exc:
            raise CommandRefused(str(exc)) from None
        self._act(ctx, decisions)
        cleared = [d.actionpoint for d in decisions if d.kind is DecisionKind.CLEAR]
        return f"cleared {', '.join(cleared)}; response now {self.engine.responses.level.label}"

    @command("SET_STATE", SetStateArgs)
    def set_state(self, ctx: StepContext, args: SetStateArgs) -> str:
        try:
            state = ApState.parse(args.state)
            decisions = self.engine.set_state(args.actionpoint, state, ctx.t)
        except ValueError as exc:
            raise CommandRefused(str(exc)) from None
        self._act(ctx, decisions)
        return f"{args.actionpoint} {state}"

    @command("RESET_STATS")
    def reset_stats(self, ctx: StepContext, args: msgspec.Struct) -> str:
        self.engine.reset_stats()
        return "FDIR statistics reset"

    @command("GET_STATS")
    def get_stats(self, ctx: StepContext, args: msgspec.Struct) -> str:
        return msgspec.json.encode(self.engine.stats()).decode()

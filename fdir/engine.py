"""The FDIR engine: watchpoints, actionpoints, health and responses wired together, without a bus.

The component (`fdir.component.FdirManager`) feeds it telemetry samples, health reports and events,
asks it to evaluate once per step and turns its decisions into events and messages. Everything here
is deterministic and takes time as an argument, so it is tested directly.

Navigation never falls back onto a component that is itself failed or hung. The navigation FDIR asks
for is `of_only` while a degrade response is active, else `stereo`; each needs its source components
(`NAVIGATION_SOURCES`) usable by the framework's typed health report (`HealthMonitor.unusable`: state
OK, stepping, not overrunning). If the wanted one is not, the other is used when it is usable and no
sensor fault rules it out (a degrade from a table actionpoint, e.g. a failed stereo camera, rules out
stereo; a built-in health degrade, e.g. overruns, does not); this is the WARN `health_navigation_fallback`.
If neither is, the rover is safe-stopped: STOP `health_navigation_lost`, its cause naming the failed
components. Both clear by themselves once the wanted navigation is usable again.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from fdir.actionpoints import Actionpoint, ApState
from fdir.config import RESERVED_PREFIX, FdirTable
from fdir.expressions import Expr, Name, Truth, names, render
from fdir.health import HealthConfig, HealthMonitor, HealthNotice
from fdir.responses import Decision, DecisionKind, Response, ResponseManager
from fdir.watchpoints import Watchpoint, WatchResult
from fsw.msgs.core import Event, HealthReport

ALL = "all"

STEREO = "stereo"
OF_ONLY = "of_only"
NAVIGATION_SOURCES: dict[str, tuple[str, ...]] = {STEREO: ("stereo", "vo"), OF_ONLY: ("of", "vo")}
"""The components each local navigation relies on: stereo hazard maps and stereo VO, or the optical-flow
hazard cues and monocular VO (the seed paper's fallback)."""

NAVIGATION_FALLBACK = "health_navigation_fallback"
NAVIGATION_LOST = "health_navigation_lost"
NAVIGATION_FAULT_KIND = "navigation_source_failed"


@dataclass(frozen=True)
class NavigationChoice:
    """The navigation to use, the one FDIR's responses asked for, and why they differ ("" if they don't).
    `lost` is set when no navigation is safe (the rover must stop); `navigation` is then stereo."""

    navigation: str
    wanted: str
    fallback: str = ""
    lost: str = ""


def choose_navigation(wanted: str, stereo_ruled_out: str, unusable: Callable[[str], str],
                      sources: Mapping[str, tuple[str, ...]] = NAVIGATION_SOURCES) -> NavigationChoice:
    """The navigation to use: `wanted` if its sources are usable, else the other one if its sources are
    usable and (for stereo) `stereo_ruled_out` is "", else none (`lost`). `unusable(component)` says why
    a component cannot be relied on ("" if it can)."""
    def problems(navigation: str) -> str:
        return ", ".join(why for why in (unusable(c) for c in sources[navigation]) if why)

    wanted_problem = problems(wanted)
    if not wanted_problem:
        return NavigationChoice(wanted, wanted)
    other = OF_ONLY if wanted == STEREO else STEREO
    other_problem = problems(other) or (stereo_ruled_out if other == STEREO else "")
    if not other_problem:
        return NavigationChoice(other, wanted, fallback=f"{wanted} navigation refused: {wanted_problem}; "
                                                        f"navigation {other} instead")
    return NavigationChoice(STEREO, wanted, lost=f"no safe navigation: {wanted} refused: {wanted_problem}; "
                                                  f"{other} refused: {other_problem}")


class UnknownName(ValueError):
    """A command named an actionpoint or response that does not exist (or has nothing to act on)."""


class FdirEngine:
    """Runs one FDIR table."""

    def __init__(self, table: FdirTable, *, self_name: str = "", start_s: float = 0.0) -> None:
        self.table = table
        self.watchpoints = {spec.name: Watchpoint(spec, armed_s=start_s) for spec in table.watchpoints}
        self.by_channel: dict[str, list[Watchpoint]] = {}
        for wp in self.watchpoints.values():
            self.by_channel.setdefault(wp.spec.channel, []).append(wp)
        self.actionpoints = {spec.name: Actionpoint(spec) for spec in table.actionpoints}
        self.responses = ResponseManager()
        self.health = HealthMonitor(table.health, self_name) if table.health is not None else None
        self.usability = self.health if self.health is not None else HealthMonitor(HealthConfig(), self_name)
        """Judges the navigation sources, also when the table's built-in health checks are disabled."""
        self.navigation_sources = dict(NAVIGATION_SOURCES)
        self.navigation_choice = NavigationChoice(STEREO, STEREO)

    # -- inputs ----------------------------------------------------------------------------------------

    def take_sample(self, channel: str, value: Any, t_s: float) -> None:
        for wp in self.by_channel.get(channel, ()):
            wp.sample(value, t_s)

    def take_frame(self, component: str, values: Mapping[str, Any], t_s: float) -> None:
        """One TelemetryFrame's values (attribute -> value) from `component`, stamped `t_s`."""
        for attr, value in values.items():
            self.take_sample(f"{component}.{attr}", value, t_s)

    def take_health(self, report: HealthReport) -> list[HealthNotice]:
        if self.health is None:
            self.usability.take_report(report)
            return []
        samples, notices = self.health.take_report(report)
        self._take_health_samples(samples, report.header.stamp_ns * 1e-9)
        return notices

    def take_event(self, event: Event) -> list[HealthNotice]:
        if self.health is None:
            return []
        samples, notices = self.health.take_event(event)
        self._take_health_samples(samples, event.header.stamp_ns * 1e-9)
        return notices

    def _take_health_samples(self, samples: list[tuple[str, int]], t_s: float) -> None:
        for channel, value in samples:
            self.take_sample(channel, value, t_s)

    # -- evaluation ------------------------------------------------------------------------------------

    def _result(self, name: str) -> WatchResult:
        return self.watchpoints[name].result

    def evaluate(self, now_s: float) -> list[Decision]:
        """Evaluate every watchpoint and actionpoint at `now_s`; returns the decisions taken."""
        for wp in self.watchpoints.values():
            wp.evaluate(now_s)
        decisions = self.responses.tick(now_s)
        for ap in self.actionpoints.values():
            if ap.state is ApState.DISABLED:
                continue
            spec = ap.spec
            if ap.evaluate(self._result):
                cause = self.explain(spec.trip_expr)
                if ap.state is ApState.ACTIVE:
                    decisions += self.responses.trip(spec.name, spec.fault_kind, spec.response, cause, now_s,
                                                     spec.hold_s)
                else:
                    decisions.append(Decision(DecisionKind.PASSIVE_TRIP, spec.name, spec.fault_kind,
                                              spec.response, f"passive, would trigger {spec.response.label}: "
                                              f"{cause}", now_s))
            elif self.responses.is_active(spec.name) and ap.clear_holds(self._result):
                assert spec.clear_expr is not None
                decisions += self.responses.clear(spec.name, by="condition", now_s=now_s,
                                                  cause=self.explain(spec.clear_expr, "clear condition"))
        return decisions + self._check_navigation(now_s)

    @property
    def navigation(self) -> str:
        """The navigation to use now (stereo or of_only), as chosen by the last `evaluate`."""
        return self.navigation_choice.navigation

    def _check_navigation(self, now_s: float) -> list[Decision]:
        """Choose the navigation (see the module docstring); hold or release the fallback warning and
        the navigation-lost stop."""
        degrades = [e for e in self.responses.active.values()
                    if e.target is Response.DEGRADE and e.actionpoint not in (NAVIGATION_FALLBACK, NAVIGATION_LOST)]
        sensor = [e for e in degrades if not e.actionpoint.startswith(RESERVED_PREFIX)]
        ruled_out = f"stereo ruled out by {sensor[0].actionpoint} ({sensor[0].fault_kind})" if sensor else ""
        choice = choose_navigation(OF_ONLY if degrades else STEREO, ruled_out, self.usability.unusable,
                                   self.navigation_sources)
        self.navigation_choice = choice
        return (self._latch(NAVIGATION_FALLBACK, Response.WARN, choice.fallback, now_s)
                + self._latch(NAVIGATION_LOST, Response.STOP, choice.lost, now_s))

    def _latch(self, name: str, response: Response, cause: str, now_s: float) -> list[Decision]:
        if cause:
            return self.responses.trip(name, NAVIGATION_FAULT_KIND, response, cause, now_s)
        return self.responses.clear(name, by="condition", now_s=now_s,
                                    cause="the wanted navigation's components are usable again")

    def explain(self, expr: Expr, prefix: str = "") -> str:
        """`[prefix <expression> is TRUE: ]wp=RESULT (channel=value, op threshold); ...` plus health detail
        (the expression is left out when it is a lone watchpoint and there is no prefix)."""
        used = sorted(names(expr))
        parts = "; ".join(self.watchpoints[n].explain() for n in used)
        text = parts if not prefix and isinstance(expr, Name) else f"{prefix} {render(expr)}".strip() + \
            f" is TRUE: {parts}"
        if self.health is not None:
            detail = self.health.detail(self.watchpoints[n].spec.channel for n in used)
            if detail:
                text += f" [{detail}]"
        return text

    # -- ground commands -------------------------------------------------------------------------------

    def clear(self, name: str, now_s: float) -> list[Decision]:
        """Ground clear: an actionpoint's name, a response label (clears all of that level), or 'all'."""
        if name == ALL:
            decisions: list[Decision] = []
            for ap_name in list(self.responses.active):
                decisions += self.responses.clear(ap_name, by="ground", now_s=now_s)
            if not decisions:
                raise UnknownName("no response is active")
            return decisions
        if name in self.actionpoints:
            if not self.responses.is_active(name):
                raise UnknownName(f"actionpoint {name!r} has no active response")
            return self.responses.clear(name, by="ground", now_s=now_s)
        try:
            response = Response.parse(name)
        except ValueError:
            raise UnknownName(f"{name!r} is neither an actionpoint, a response nor 'all'") from None
        decisions = self.responses.clear_response(response, by="ground", now_s=now_s)
        if not decisions:
            raise UnknownName(f"no active {response.label} response")
        return decisions

    def set_state(self, name: str, state: ApState, now_s: float) -> list[Decision]:
        """Change an actionpoint's state; leaving ACTIVE releases its response, entering it re-arms it."""
        ap = self.actionpoints.get(name)
        if ap is None:
            raise UnknownName(f"no actionpoint {name!r}")
        ap.state = state
        ap.stats.last_result = Truth.FALSE
        if state is ApState.ACTIVE:
            return []
        return self.responses.clear(name, by="state", now_s=now_s, cause=f"actionpoint set {state}")

    def reset_stats(self) -> None:
        for wp in self.watchpoints.values():
            wp.reset_stats()
        for ap in self.actionpoints.values():
            ap.reset_stats()

    # -- status ----------------------------------------------------------------------------------------

    @property
    def trips(self) -> int:
        return sum(ap.stats.trips for ap in self.actionpoints.values())

    def stats(self) -> dict[str, Any]:
        return {
            "watchpoints": {n: wp.stats.as_dict() for n, wp in self.watchpoints.items()},
            "actionpoints": {n: {"state": str(ap.state), **ap.stats.as_dict()}
                             for n, ap in self.actionpoints.items()},
            "active": {n: e.effective.label for n, e in self.responses.active.items()},
        }

"""Component and rate-group health, in the spirit of F Prime's Health component.

Consumes the scheduler's `HealthReport`s (`/fsw/health`) and its events (`/fsw/events`):
- heartbeat: a monitored component that is not FAILED but whose step count does not advance for
  `warn_reports` reports in a row is late (warning), for `fatal_reports` it is dead (fatal).
- failures: a FAILED component is counted as failed at once (from the `component_failed` event, or the
  report's state), and as critical when listed in `critical` (a critical component that is dead by
  heartbeat counts too); it is not judged by heartbeat while FAILED. DISABLED components (ground's
  choice) are not judged at all.
- overruns: new rate-group overruns since the previous report (from `group_overruns`, and counted as
  they happen from `rate_group_overrun` events; the report corrects events lost to throttling).
- failures and restarts: a failure between two reports whose event was lost (throttled, or a crash
  and restart within one period) is still seen, from the report's typed `failures` count.
- usability (`unusable`): whether a component can be relied on right now, from the typed report only:
  its state is OK, it stepped since the previous report, and it did not overrun its rate group in the
  last one (a step that hangs or runs slow). FDIR uses it to never switch navigation onto a component
  that is itself failed or hung (`fdir.engine`).

The results are published as samples of reserved `fsw.*` channels (`fsw` is the framework's name, no
component may use it), so the table's watchpoints bind to them like to any other telemetry; the
built-in health watchpoints and actionpoints in `fdir.config` do exactly that.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from fsw.msgs.core import ComponentHealth, Event, HealthReport

HEALTH_SOURCE = "fsw"

HEALTH_CHANNELS: dict[str, type] = {
    "fsw.missed_reports_max": int,
    "fsw.failed_components": int,
    "fsw.critical_failed": int,
    "fsw.new_overruns": int,
    "fsw.overruns": int,
    "fsw.restarts": int,
}
"""Channels the health monitor publishes (name -> value type)."""


@dataclass(frozen=True)
class HealthConfig:
    """Heartbeat limits, which components matter, and when overruns count as persisting."""

    warn_reports: int = 3
    fatal_reports: int = 6
    critical: tuple[str, ...] = ()
    ignore: tuple[str, ...] = ()
    overrun_reports: int = 3

    def __post_init__(self) -> None:
        if self.warn_reports < 1:
            raise ValueError(f"warn_reports {self.warn_reports}: must be >= 1")
        if self.fatal_reports <= self.warn_reports:
            raise ValueError(f"fatal_reports {self.fatal_reports}: must be > warn_reports "
                             f"({self.warn_reports})")
        if self.overrun_reports < 1:
            raise ValueError(f"overrun_reports {self.overrun_reports}: must be >= 1")


@dataclass(frozen=True)
class HealthNotice:
    """Something worth an event: kind is heartbeat_warn, heartbeat_fatal, failed, restarted, recovered."""

    kind: str
    component: str
    text: str


@dataclass
class _ComponentState:
    steps: int
    missed: int = 0
    failed: bool = False
    restarts: int = 0
    level: str = "ok"
    state: str = "OK"
    failures: int = 0
    overruns: int = 0
    new_overruns: int = 0


@dataclass
class HealthMonitor:
    """Keeps per-component heartbeat state; turns reports and events into `fsw.*` samples."""

    config: HealthConfig
    self_name: str = ""
    components: dict[str, _ComponentState] = field(default_factory=dict)
    reports: int = 0
    _overruns: dict[str, int] = field(default_factory=dict)
    _overruns_at_report: int = 0

    def _monitored(self, name: str) -> bool:
        return name != self.self_name and name not in self.config.ignore

    def take_event(self, event: Event) -> tuple[list[tuple[str, int]], list[HealthNotice]]:
        """A scheduler event; returns (channel, value) samples and notices (empty for other events)."""
        if event.header.source != HEALTH_SOURCE:
            return [], []
        if event.event_id == "rate_group_overrun":
            group = str(event.args.get("group", "?"))
            self._overruns[group] = self._overruns.get(group, 0) + 1
            return [("fsw.overruns", self.total_overruns)], []
        component = str(event.args.get("component", ""))
        if not component or not self._monitored(component):
            return [], []
        state = self.components.setdefault(component, _ComponentState(steps=-1))
        if event.event_id == "component_failed":
            state.failures += 1
        if event.event_id == "component_failed" and not state.failed:
            state.failed = True
            return self._failure_samples(), [HealthNotice("failed", component,
                                                          f"component '{component}' failed: {event.message}")]
        if event.event_id == "component_restarted" and state.failed:
            state.failed = False
            state.restarts += 1
            return self._failure_samples(), [HealthNotice("restarted", component,
                                                          f"component '{component}' restarted")]
        return [], []

    def take_report(self, report: HealthReport) -> tuple[list[tuple[str, int]], list[HealthNotice]]:
        """A health report; returns samples of every `fsw.*` channel and the notices it gives rise to."""
        self.reports += 1
        notices: list[HealthNotice] = []
        restarts = 0
        for comp in report.components:
            if not self._monitored(comp.name):
                continue
            restarts += comp.restarts
            notices += self._judge(comp)
        for group, count in report.group_overruns.items():
            self._overruns[group] = max(self._overruns.get(group, 0), count)
        total = self.total_overruns
        new_overruns = total - self._overruns_at_report
        self._overruns_at_report = total
        samples = [("fsw.missed_reports_max", max((s.missed for s in self.components.values()), default=0)),
                   *self._failure_samples(),
                   ("fsw.new_overruns", new_overruns), ("fsw.overruns", total), ("fsw.restarts", restarts)]
        return samples, notices

    def _judge(self, comp: ComponentHealth) -> list[HealthNotice]:
        name, state, steps, restarts = comp.name, comp.state, comp.steps, comp.restarts
        known = self.components.get(name)
        if known is None or known.steps < 0:
            failed = state == "FAILED" or (known is not None and known.failed)
            self.components[name] = _ComponentState(steps=steps, failed=failed, restarts=restarts, state=state,
                                                    failures=comp.failures, overruns=comp.overruns)
            return []
        notices: list[HealthNotice] = []
        unseen_failures = comp.failures - known.failures
        if unseen_failures > 0 and state != "FAILED":
            notices.append(HealthNotice("failed", name, f"component '{name}' failed {unseen_failures} time(s) "
                                                        f"since the previous health report ({comp.failures} "
                                                        "so far)"))
        known.failures = comp.failures
        known.state = state
        known.new_overruns = max(0, comp.overruns - known.overruns)
        known.overruns = comp.overruns
        if restarts > known.restarts:
            notices.append(HealthNotice("restarted", name,
                                        f"component '{name}' restarted ({restarts} so far)"))
        known.restarts = restarts
        if state == "DISABLED":
            known.missed, known.failed, known.steps, known.level = 0, False, steps, "ok"
            return notices
        was_failed = known.failed
        known.failed = state == "FAILED"
        if known.failed and not was_failed:
            notices.append(HealthNotice("failed", name, f"component '{name}' is FAILED"))
        known.missed = 0 if steps > known.steps or known.failed else known.missed + 1
        known.steps = steps
        level = ("fatal" if known.missed >= self.config.fatal_reports else
                 "warn" if known.missed >= self.config.warn_reports else "ok")
        if level != known.level:
            if level == "ok":
                notices.append(HealthNotice("recovered", name, f"component '{name}' is stepping again"))
            else:
                text = f"component '{name}' has not stepped for {known.missed} health reports"
                notices.append(HealthNotice(f"heartbeat_{level}", name, text))
            known.level = level
        return notices

    def _failure_samples(self) -> list[tuple[str, int]]:
        failed = [n for n, s in self.components.items() if s.failed]
        dead = [n for n, s in self.components.items() if s.missed >= self.config.fatal_reports]
        critical = {n for n in (*failed, *dead) if n in self.config.critical}
        return [("fsw.failed_components", len(failed)), ("fsw.critical_failed", len(critical))]

    def unusable(self, name: str) -> str:
        """Why component `name` cannot be relied on now ("" when it can, or when no report named it yet),
        judged from the typed health reports: not OK (FAILED, DISABLED, INHIBITED...), not stepping since
        the previous report (a hang), or overrunning its rate group in the last one (hung or slow)."""
        known = self.components.get(name)
        if known is None or known.steps < 0:
            return ""
        if known.state != "OK":
            return f"'{name}' is {known.state}"
        if known.failed:
            return f"'{name}' failed"
        if known.missed > 0:
            return f"'{name}' has not stepped for {known.missed} health report(s) (hung)"
        if known.new_overruns > 0:
            return f"'{name}' overran its rate group {known.new_overruns} time(s) in the last health report " \
                   "(hung or slow)"
        return ""

    @property
    def total_overruns(self) -> int:
        return sum(self._overruns.values())

    def detail(self, channels: Iterable[str]) -> str:
        """Which components are behind the `fsw.*` channels named (for a decision's cause)."""
        parts: list[str] = []
        wanted = set(channels)
        if "fsw.missed_reports_max" in wanted:
            late = [f"{n} ({s.missed} reports)" for n, s in self.components.items() if s.missed > 0]
            if late:
                parts.append("not stepping: " + ", ".join(late))
        if wanted & {"fsw.failed_components", "fsw.critical_failed"}:
            failed = [n + (" [critical]" if n in self.config.critical else "")
                      for n, s in self.components.items() if s.failed]
            if failed:
                parts.append("failed: " + ", ".join(failed))
        if wanted & {"fsw.new_overruns", "fsw.overruns"} and self._overruns:
            parts.append("overruns: " + ", ".join(f"{g}={c}" for g, c in self._overruns.items() if c))
        return "; ".join(parts)

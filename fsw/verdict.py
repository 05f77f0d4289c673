"""The run verdict: did a run pass its checks? One pure function over the summary dict, so `fsw run`,
`fsw node`, the benches and campaigns judge a run the same way, and a test can judge any summary.

A run passes when nothing below holds, and its exit code is then 0:

- it was stopped by a signal (exit code 128 + the signal's number: 130 SIGINT, 143 SIGTERM, 129 SIGHUP);
- the rover collided with a rock;
- the scenario has a goal and the rover did not reach it (a safe stop included: the behaviour may be
  right, but the mission failed); a run without a goal must run to its end, not stop early;
- a component was left in a state other than OK or DISABLED (FAILED after its restarts, hung, ...);
- while recording, a message was published and not logged (`published - excluded != logged`: the
  recorder's configuration may exclude topics, nothing else may lose a message), the recorder counted
  messages it accepted and could not write, or it failed;
- (split runs) a stepping part did not finish the run (lost, killed or stopped on its own), or the run
  reports another error (`run_errors`, e.g. a lock-step timeout).

Any of these but a signal gives exit code 1.
"""

from __future__ import annotations

import signal
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

EXIT_PASSED = 0
EXIT_FAILED = 1
SIGNAL_EXIT_BASE = 128
"""A run ended by signal N exits 128 + N, as a shell reports a process killed by it."""

SETTLED_STATES = frozenset({"OK", "DISABLED"})
"""Component states a run may end in: running, or switched off on purpose (by command)."""

GOAL_STOP_KINDS = frozenset({"goal_reached", "target_reached"})
"""Stop kinds that are the mission ending well, not a safe stop."""

RECORDER_STOP = "recorder failed"
"""How the stop reason of a run stopped by its recorder's failure begins (told by the recorder's reason)."""

MAX_LISTED = 3
"""How many collisions or components a reason names before it says how many more there are."""


@dataclass(frozen=True)
class Verdict:
    """Passed or not, why (each reason one short clause), and the process exit code that says it."""

    passed: bool
    reasons: tuple[str, ...]
    exit_code: int

    def as_dict(self) -> dict[str, Any]:
        return {"passed": self.passed, "reasons": list(self.reasons)}

    def line(self) -> str:
        """The last line a run prints: `PASSED: goal reached` or `FAILED: reason; reason`."""
        return f"{'PASSED' if self.passed else 'FAILED'}: {'; '.join(self.reasons)}"


def signal_exit_code(name: str) -> int:
    """128 + the number of the signal called `name` ("SIGTERM" -> 143); ValueError for an unknown name."""
    try:
        return SIGNAL_EXIT_BASE + int(signal.Signals[name])
    except KeyError:
        raise ValueError(f"summary signal: {name!r} is not a signal name (e.g. 'SIGTERM')") from None


def run_verdict(summary: Mapping[str, Any], *, mission: bool = True) -> Verdict:
    """Judge a run from its summary (see the module docstring for the rules). `mission=False` judges one
    stepping part of a split run, whose mission (collisions, goal) the recording part judges: only the
    signal, its components, its recording and parts lost count."""
    signal_name = summary.get("signal")
    failures = [
        *([f"interrupted by {signal_name} at {float(summary.get('sim_time_s', 0.0)):.1f} s"] if signal_name else []),
        *(collision_reasons(summary) if mission else []),
        *(goal_reasons(summary) if mission else []),
        *component_reasons(summary.get("components") or {}),
        *telemetry_reasons(summary),
        *[f"part '{name}' did not finish the run" for name in summary.get("parts_lost") or []],
        *[str(error) for error in summary.get("run_errors") or []],
    ]
    if failures:
        code = signal_exit_code(signal_name) if signal_name else EXIT_FAILED
        return Verdict(False, tuple(failures), code)
    return Verdict(True, (pass_reason(summary, mission=mission),), EXIT_PASSED)


def pass_reason(summary: Mapping[str, Any], *, mission: bool = True) -> str:
    if mission and summary.get("has_goal"):
        return "goal reached"
    what = "" if mission else "part "
    return f"{what}ran to its end ({float(summary.get('sim_time_s', 0.0)):.1f} s{', no goal' if mission else ''})"


def _more(listed: Sequence[str], total: int) -> str:
    text = ", ".join(listed)
    return f"{text} and {total - len(listed)} more" if total > len(listed) else text


def collision_reasons(summary: Mapping[str, Any]) -> list[str]:
    count = int(summary.get("collisions") or 0)
    if count <= 0:
        return []
    log = list(summary.get("collision_log") or [])[:MAX_LISTED]
    if not log:
        return [f"{count} collision{'s' if count > 1 else ''}"]
    where = [f"a {float(c['rock_height']):.2f} m rock at ({float(c['rock_x']):.1f}, {float(c['rock_y']):.1f}) "
             f"at {float(c['t']):.1f} s" for c in log]
    return [f"collision with {_more(where, count)}"]


def _safe_stops(summary: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    return [s for s in summary.get("stops") or [] if s.get("kind") not in GOAL_STOP_KINDS
            and not str(s.get("reason", "")).startswith(tuple(GOAL_STOP_KINDS))]


def goal_reasons(summary: Mapping[str, Any]) -> list[str]:
    """A goal not reached (with what ended the run), or a goal-less run that stopped before its end."""
    stop_reason = summary.get("stop_reason") or ""
    if not summary.get("has_goal"):
        if summary.get("signal") or not stop_reason or stop_reason.startswith(RECORDER_STOP):
            return []
        return [f"stopped before its end: {stop_reason}"]
    if summary.get("goal_reached") or summary.get("outcome") == "goal_reached":
        return []
    details = []
    outcome = summary.get("outcome") or ""
    if outcome and outcome != "running":
        details.append(f"outcome {outcome}")
    distance = summary.get("goal_distance_m")
    if distance is not None:
        details.append(f"{float(distance):.1f} m from the goal")
    stops = _safe_stops(summary)
    if stops:
        first = stops[0]
        details.append(f"safe stop at {float(first['t']):.1f} s by {first.get('source') or '?'}: "
                       f"{first.get('kind') or first.get('reason', '')}")
    if stop_reason and not summary.get("signal"):
        details.append(f"run stopped: {stop_reason}")
    elif not stop_reason and outcome != "time_limit":
        details.append(f"time limit {float(summary.get('sim_time_s', 0.0)):.1f} s")
    return [f"goal not reached ({', '.join(details)})" if details else "goal not reached"]


def component_reasons(components: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """One reason per component left in a state a run may not end in (FAILED, hung, ...)."""
    reasons = []
    for name, entry in components.items():
        state = str(entry.get("state", ""))
        if state in SETTLED_STATES:
            continue
        restarts = int(entry.get("restarts") or 0)
        error = entry.get("last_error") or ""
        reasons.append(f"component '{name}' left {state} after {restarts} restart{'s' if restarts != 1 else ''}"
                       + (f" ({error})" if error else ""))
    return reasons


def telemetry_reasons(summary: Mapping[str, Any]) -> list[str]:
    """Messages published and not logged, messages the recorder lost, a recorder failure (when recording)."""
    if not summary.get("recording"):
        return []
    reasons = []
    published = int(summary.get("messages_published") or 0)
    excluded = int(summary.get("messages_excluded") or 0)
    logged = int(summary.get("messages_logged") or 0)
    lost = int(summary.get("messages_lost") or 0)
    missing = published - excluded - logged
    errors = summary.get("recorder_errors") or {}
    named = [f"{kind} {count}" if isinstance(count, int) else str(kind) for kind, count in sorted(errors.items())]
    on = f" (recorder errors: {_more(named[:MAX_LISTED], len(named))})" if named else ""
    if missing > 0:
        reasons.append(f"{missing} message{'s' if missing != 1 else ''} published and not logged{on}")
    elif missing < 0:
        reasons.append(f"{-missing} more messages logged than published and not excluded "
                       f"({logged} logged, {published} published, {excluded} excluded)")
    if lost > 0 and missing <= 0:
        reasons.append(f"recorder lost {lost} message{'s' if lost != 1 else ''}{on}")
    failure = summary.get("recorder_failure")
    if failure:
        reasons.append(f"recorder failed: {failure}")
    return reasons

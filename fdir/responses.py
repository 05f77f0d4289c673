"""Responses, prioritised as PX4's failsafe framework: the most severe active response wins.

Order: none < warn < degrade (switch to optical-flow-only local navigation) < hold (pause in place)
< stop (stop and wait) < safe_mode. Each tripped actionpoint holds its response active ("latched")
until its own clear condition holds or the ground clears it; several can be active at once, and the
winner is the most severe (ties: the earliest tripped). An actionpoint may ask for "hold then act"
(PX4's hold delay): its response is `hold` for `hold_s` seconds, then the configured one.

Every change is a `Decision` naming its cause: TRIP, ACT (a hold delay ran out), CLEAR, and ESCALATE /
DEESCALATE whenever the winning response changes (PASSIVE_TRIP is the engine's: a passive actionpoint
that would have tripped).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass


class Response(enum.IntEnum):
    """Responses by severity."""

    NONE = 0
    WARN = 1
    DEGRADE = 2
    HOLD = 3
    STOP = 4
    SAFE_MODE = 5

    @property
    def label(self) -> str:
        return self.name.lower()

    @property
    def stops_rover(self) -> bool:
        """hold, stop and safe_mode all mean: the rover must not drive."""
        return self >= Response.HOLD

    @classmethod
    def parse(cls, text: str) -> Response:
        try:
            return cls[text.strip().upper()]
        except KeyError:
            choices = ", ".join(r.label for r in cls if r is not cls.NONE)
            raise ValueError(f"unknown response {text!r} (choose from {choices})") from None


class DecisionKind(enum.StrEnum):
    TRIP = "trip"
    PASSIVE_TRIP = "passive_trip"
    ACT = "act"
    CLEAR = "clear"
    ESCALATE = "escalate"
    DEESCALATE = "deescalate"


@dataclass(frozen=True)
class Decision:
    """One FDIR decision: what happened, to which actionpoint/response, and why."""

    kind: DecisionKind
    actionpoint: str
    fault_kind: str
    response: Response
    cause: str
    time_s: float
    previous: Response = Response.NONE
    by: str = ""


@dataclass
class ActiveResponse:
    """A latched response: which actionpoint tripped it, when, and what it does now."""

    actionpoint: str
    fault_kind: str
    target: Response
    effective: Response
    tripped_s: float
    act_at_s: float | None
    cause: str


class ResponseManager:
    """Holds the active responses and decides the winner."""

    def __init__(self) -> None:
        self.active: dict[str, ActiveResponse] = {}

    def winner(self) -> ActiveResponse | None:
        """The most severe effective response (earliest tripped among equals), or None."""
        best: ActiveResponse | None = None
        for entry in self.active.values():
            if best is None or entry.effective > best.effective or (
                    entry.effective == best.effective and entry.tripped_s < best.tripped_s):
                best = entry
        return best

    @property
    def level(self) -> Response:
        best = self.winner()
        return best.effective if best else Response.NONE

    def is_active(self, actionpoint: str) -> bool:
        return actionpoint in self.active

    def trip(self, actionpoint: str, fault_kind: str, response: Response, cause: str, now_s: float,
             hold_s: float = 0.0) -> list[Decision]:
        """Latch `response` for `actionpoint` (a no-op if it is already latched)."""
        if response is Response.NONE:
            raise ValueError(f"actionpoint {actionpoint!r}: cannot trip response 'none'")
        if actionpoint in self.active:
            return []
        before = self._winner_state()
        holding = hold_s > 0 and response is not Response.HOLD
        effective = Response.HOLD if holding else response
        self.active[actionpoint] = ActiveResponse(actionpoint, fault_kind, response, effective, now_s,
                                                  now_s + hold_s if holding else None, cause)
        decisions = [Decision(DecisionKind.TRIP, actionpoint, fault_kind, effective, cause, now_s)]
        return decisions + self._winner_change(before, now_s)

    def tick(self, now_s: float) -> list[Decision]:
        """Hold-then-act: switch every entry whose hold delay has run out to its configured response."""
        decisions: list[Decision] = []
        for entry in self.active.values():
            if entry.act_at_s is not None and now_s >= entry.act_at_s:
                before = self._winner_state()
                previous = entry.effective
                entry.effective, entry.act_at_s = entry.target, None
                decisions.append(Decision(DecisionKind.ACT, entry.actionpoint, entry.fault_kind, entry.target,
                                          f"hold delay over: {entry.cause}", now_s, previous))
                decisions += self._winner_change(before, now_s)
        return decisions

    def clear(self, actionpoint: str, *, by: str, now_s: float, cause: str = "") -> list[Decision]:
        """Release `actionpoint`'s response (`by` is 'condition', 'ground' or 'state')."""
        entry = self.active.get(actionpoint)
        if entry is None:
            return []
        before = self._winner_state()
        del self.active[actionpoint]
        reason = cause or f"cleared by {by}"
        decisions = [Decision(DecisionKind.CLEAR, actionpoint, entry.fault_kind, entry.effective, reason,
                              now_s, entry.effective, by)]
        return decisions + self._winner_change(before, now_s)

    def clear_response(self, response: Response, *, by: str, now_s: float) -> list[Decision]:
        """Release every active entry whose configured or current response is `response`."""
        names = [n for n, e in self.active.items() if response in (e.target, e.effective)]
        decisions: list[Decision] = []
        for name in names:
            decisions += self.clear(name, by=by, now_s=now_s, cause=f"{response.label} cleared by {by}")
        return decisions

    def _winner_state(self) -> tuple[Response, str]:
        best = self.winner()
        return (best.effective, best.actionpoint) if best else (Response.NONE, "")

    def _winner_change(self, before: tuple[Response, str], now_s: float) -> list[Decision]:
        level, name = self._winner_state()
        if level == before[0]:
            return []
        kind = DecisionKind.ESCALATE if level > before[0] else DecisionKind.DEESCALATE
        best = self.winner()
        if best is None:
            return [Decision(kind, before[1], "", Response.NONE, "no response active", now_s, before[0])]
        return [Decision(kind, name, best.fault_kind, level, best.cause, now_s, before[0])]

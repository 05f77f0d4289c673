"""Actionpoints: a boolean expression over watchpoints that, when it becomes true, trips a response.

Three-valued logic: a watchpoint that is TRUE/FALSE is that truth value; a STALE one counts as
`stale_is` and one in ERROR as `error_is` — each "true", "false" or "unknown" (the default). The
expression is evaluated with Kleene logic (see `fdir.expressions`) and the actionpoint trips only on
TRUE: UNKNOWN never trips, and never clears either.

- A trip is a rising edge: the result becomes TRUE after not being TRUE. An actionpoint the ground
  cleared while its expression stays TRUE re-arms only once the expression has been not-TRUE.
- States: ACTIVE (trips its response), PASSIVE (evaluates, counts and reports, triggers nothing),
  DISABLED (not evaluated).
- The clear condition is another expression, or `ground` (only a ground command clears it). A
  condition clear needs the clear expression TRUE *and* the trip expression not TRUE, so a badly
  chosen pair cannot flap. Hysteresis comes from the watchpoints: clear on a lower threshold, with
  its own persistence.
"""

from __future__ import annotations

import enum
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from fdir.expressions import Expr, Truth, evaluate, names, parse
from fdir.responses import Response
from fdir.watchpoints import WatchResult

GROUND = "ground"
TRUTH_LABELS = {"true": Truth.TRUE, "false": Truth.FALSE, "unknown": Truth.UNKNOWN}


class ApState(enum.StrEnum):
    ACTIVE = "ACTIVE"
    PASSIVE = "PASSIVE"
    DISABLED = "DISABLED"

    @classmethod
    def parse(cls, text: str) -> ApState:
        try:
            return cls[text.strip().upper()]
        except KeyError:
            raise ValueError(f"unknown actionpoint state {text!r} "
                             "(choose from active, passive, disabled)") from None


def _truth_label(field_name: str, text: str) -> Truth:
    try:
        return TRUTH_LABELS[text.strip().lower()]
    except KeyError:
        raise ValueError(f"{field_name} {text!r}: must be one of true, false, unknown") from None


@dataclass(frozen=True)
class ActionpointSpec:
    """A parsed, checked actionpoint definition."""

    name: str
    expression: str
    fault_kind: str
    response: Response
    clear: str = GROUND
    state: ApState = ApState.ACTIVE
    stale_is: str = "unknown"
    error_is: str = "unknown"
    hold_s: float = 0.0
    description: str = ""
    trip_expr: Expr = field(init=False, repr=False, compare=False)
    clear_expr: Expr | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", self.name):
            raise ValueError(f"name {self.name!r}: actionpoint names are identifiers (letters, digits, _)")
        if not re.fullmatch(r"[a-z][a-z0-9_]*", self.fault_kind):
            raise ValueError(f"fault_kind {self.fault_kind!r}: expected a lower-case label "
                             "such as 'motor_stall'")
        if self.response is Response.NONE:
            raise ValueError("response 'none' triggers nothing: use state = 'passive' to only report")
        _truth_label("stale_is", self.stale_is)
        _truth_label("error_is", self.error_is)
        if not (math.isfinite(self.hold_s) and self.hold_s >= 0):
            raise ValueError(f"hold_s {self.hold_s!r}: must be a finite number of seconds >= 0")
        try:
            object.__setattr__(self, "trip_expr", parse(self.expression))
        except ValueError as exc:
            raise ValueError(f"expression: {exc}") from None
        clear_expr = None
        if self.clear.strip() != GROUND:
            try:
                clear_expr = parse(self.clear)
            except ValueError as exc:
                raise ValueError(f"clear: {exc} (or 'ground')") from None
        object.__setattr__(self, "clear_expr", clear_expr)

    def watchpoints(self) -> frozenset[str]:
        """Every watchpoint the trip and clear expressions use."""
        found = names(self.trip_expr)
        return found | names(self.clear_expr) if self.clear_expr is not None else found


@dataclass
class ActionpointStats:
    evaluations: int = 0
    trips: int = 0
    last_result: Truth = Truth.FALSE

    def as_dict(self) -> dict[str, Any]:
        return {"evaluations": self.evaluations, "trips": self.trips, "last_result": self.last_result.name}


WatchLookup = Callable[[str], WatchResult]


class Actionpoint:
    """An actionpoint's running state."""

    def __init__(self, spec: ActionpointSpec) -> None:
        self.spec = spec
        self.state = spec.state
        self.stats = ActionpointStats()
        self._stale = _truth_label("stale_is", spec.stale_is)
        self._error = _truth_label("error_is", spec.error_is)

    def truth(self, result: WatchResult) -> Truth:
        """A watchpoint result as this actionpoint reads it."""
        if result is WatchResult.TRUE:
            return Truth.TRUE
        if result is WatchResult.FALSE:
            return Truth.FALSE
        return self._stale if result is WatchResult.STALE else self._error

    def evaluate(self, lookup: WatchLookup) -> bool:
        """Evaluate the trip expression; True on a trip (rising edge to TRUE). DISABLED: never."""
        if self.state is ApState.DISABLED:
            return False
        result = evaluate(self.spec.trip_expr, lambda name: self.truth(lookup(name)))
        rising = result is Truth.TRUE and self.stats.last_result is not Truth.TRUE
        self.stats.evaluations += 1
        self.stats.last_result = result
        if rising:
            self.stats.trips += 1
        return rising

    def clear_holds(self, lookup: WatchLookup) -> bool:
        """Whether the clear condition holds now (never for a ground-only clear)."""
        if self.spec.clear_expr is None or self.stats.last_result is Truth.TRUE:
            return False
        return evaluate(self.spec.clear_expr, lambda name: self.truth(lookup(name))) is Truth.TRUE

    def reset_stats(self) -> None:
        self.stats.evaluations = 0
        self.stats.trips = 0

"""Watchpoints: a comparison on one named telemetry channel, with persistence and staleness.

In the spirit of the cFS Limit Checker's watchpoints, but bound to typed telemetry channels by name
(`<component>.<telemetry attribute>`, as carried by `TelemetryFrame`s on `/tlm/<component>`).

A watchpoint evaluates to
- TRUE when the last `persistence` samples in a row all breached (satisfied the comparison);
- FALSE otherwise (including before its first sample, while not stale);
- STALE when no sample arrived within `stale_after_s` seconds. Before the first sample the time the
  watchpoint was armed counts as the reference, so a starting system has one staleness age to deliver;
- ERROR when the last sample could not be judged: NaN, or a value of the wrong type.

Any sample that does not breach (including an ERROR one) resets the consecutive count.
"""

from __future__ import annotations

import enum
import math
import operator
import re
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

Threshold = float | int | bool | str

COMPARISONS: dict[str, Callable[[Any, Any], bool]] = {
    "<": operator.lt,
    "<=": operator.le,
    ">": operator.gt,
    ">=": operator.ge,
    "==": operator.eq,
    "!=": operator.ne,
}
ORDERING = frozenset({"<", "<=", ">", ">="})
CHANNEL_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*\.[A-Za-z_][A-Za-z0-9_]*$")


class WatchResult(enum.StrEnum):
    TRUE = "TRUE"
    FALSE = "FALSE"
    STALE = "STALE"
    ERROR = "ERROR"


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def threshold_kind(threshold: Threshold) -> str:
    """'bool', 'number' or 'str': what type of sample the threshold can be compared with."""
    if isinstance(threshold, bool):
        return "bool"
    if _is_number(threshold):
        return "number"
    if isinstance(threshold, str):
        return "str"
    raise ValueError(f"threshold {threshold!r}: must be a number, a bool or a string")


@dataclass(frozen=True)
class WatchpointSpec:
    """What to watch: `channel op threshold`, `persistence` samples in a row, stale after an age."""

    name: str
    channel: str
    op: str
    threshold: Threshold
    persistence: int = 1
    stale_after_s: float | None = None
    description: str = ""

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", self.name):
            raise ValueError(f"name {self.name!r}: watchpoint names are identifiers (letters, digits, _)")
        if not CHANNEL_NAME.match(self.channel):
            raise ValueError(f"channel {self.channel!r}: expected '<component>.<telemetry attribute>'")
        if self.op not in COMPARISONS:
            raise ValueError(f"comparison {self.op!r}: must be one of {', '.join(COMPARISONS)}")
        kind = threshold_kind(self.threshold)
        if kind == "number" and math.isnan(float(self.threshold)):
            raise ValueError(f"threshold {self.threshold!r}: NaN can never be compared")
        if kind != "number" and self.op in ORDERING:
            raise ValueError(f"comparison {self.op!r} needs a numeric threshold, got {self.threshold!r} "
                             f"({kind}); use == or !=")
        persistence = self.persistence
        if isinstance(persistence, bool) or not isinstance(persistence, int) or persistence < 1:
            raise ValueError(f"persistence {self.persistence!r}: must be an integer >= 1 (samples in a row)")
        age = self.stale_after_s
        if age is not None and not (math.isfinite(age) and age > 0):
            raise ValueError(f"stale_after_s {self.stale_after_s!r}: must be a finite number of seconds > 0")

    def breaches(self, value: Any) -> bool | None:
        """Whether one sample satisfies the comparison; None when it cannot be judged (NaN, wrong type)."""
        value = _plain(value)
        kind = threshold_kind(self.threshold)
        if kind == "number":
            if not _is_number(value) or (isinstance(value, float) and math.isnan(value)):
                return None
        elif kind == "bool":
            if not isinstance(value, bool):
                return None
        elif not isinstance(value, str):
            return None
        return bool(COMPARISONS[self.op](value, self.threshold))

    def describe(self) -> str:
        text = f"{self.channel} {self.op} {self.threshold!r}"
        if self.persistence > 1:
            text += f" for {self.persistence} samples"
        return text


def _plain(value: Any) -> Any:
    """numpy scalars become Python scalars (np.bool_ is not a bool, np.int64 not an int)."""
    item = getattr(value, "item", None)
    if item is not None and type(value).__module__ == "numpy":
        return item()
    return value


@dataclass
class WatchpointStats:
    """Counters since the last reset, plus the latest state."""

    evaluations: int = 0
    samples: int = 0
    errors: int = 0
    transitions: Counter[str] = field(default_factory=Counter)
    last_value: Any = None
    last_sample_s: float | None = None
    consecutive: int = 0
    result: WatchResult = WatchResult.FALSE

    def as_dict(self) -> dict[str, Any]:
        return {"evaluations": self.evaluations, "samples": self.samples, "errors": self.errors,
                "transitions": dict(self.transitions), "last_value": self.last_value,
                "last_sample_s": self.last_sample_s, "consecutive": self.consecutive,
                "result": str(self.result)}


class Watchpoint:
    """A watchpoint's running state: feed it samples, evaluate it at a time."""

    def __init__(self, spec: WatchpointSpec, *, armed_s: float = 0.0) -> None:
        self.spec = spec
        self.armed_s = armed_s
        self.stats = WatchpointStats()
        self._last_breach: bool | None = False
        self._sampled = False

    @property
    def result(self) -> WatchResult:
        return self.stats.result

    def sample(self, value: Any, t_s: float) -> WatchResult:
        """Take one sample stamped `t_s`; returns the result it leaves (without a staleness check)."""
        s = self.stats
        s.samples += 1
        s.last_value = _plain(value)
        s.last_sample_s = t_s if s.last_sample_s is None else max(s.last_sample_s, t_s)
        breach = self.spec.breaches(value)
        self._last_breach = breach
        self._sampled = True
        if breach is None:
            s.errors += 1
        s.consecutive = s.consecutive + 1 if breach else 0
        self._set(self._sample_result())
        return s.result

    def evaluate(self, now_s: float) -> WatchResult:
        """The result at `now_s`: STALE if no sample within the staleness age, else from the samples."""
        self.stats.evaluations += 1
        self._set(WatchResult.STALE if self.is_stale(now_s) else self._sample_result())
        return self.stats.result

    def is_stale(self, now_s: float) -> bool:
        age = self.spec.stale_after_s
        if age is None:
            return False
        reference = self.stats.last_sample_s if self.stats.last_sample_s is not None else self.armed_s
        return now_s - reference > age

    def reset_stats(self) -> None:
        """Zero the counters; the latest value, time, consecutive count and result are kept."""
        s = self.stats
        s.evaluations = s.samples = s.errors = 0
        s.transitions.clear()

    def _sample_result(self) -> WatchResult:
        if not self._sampled:
            return WatchResult.FALSE
        if self._last_breach is None:
            return WatchResult.ERROR
        return WatchResult.TRUE if self.stats.consecutive >= self.spec.persistence else WatchResult.FALSE

    def _set(self, result: WatchResult) -> None:
        if result is not self.stats.result:
            self.stats.transitions[f"{self.stats.result}->{result}"] += 1
            self.stats.result = result

    def explain(self) -> str:
        """`name=RESULT (channel=value op threshold)` for event texts."""
        s = self.stats
        value = "no sample" if s.last_sample_s is None else f"{s.last_value!r}"
        w = self.spec
        run = f", {min(s.consecutive, w.persistence)}/{w.persistence} in a row" if w.persistence > 1 else ""
        return f"{w.name}={s.result} ({w.channel}={value}, {w.op} {w.threshold!r}{run})"

"""Watchpoints: comparisons, persistence, staleness, ERROR on NaN / wrong type, statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fdir.watchpoints import Watchpoint, WatchpointSpec, WatchResult


def spec(**kw) -> WatchpointSpec:
    base = {"name": "w", "channel": "comp.value", "op": ">", "threshold": 10.0}
    base.update(kw)
    return WatchpointSpec(**base)


@pytest.mark.parametrize(("op", "value", "expected"), [
    ("<", 9.0, True), ("<", 10.0, False), ("<=", 10.0, True), ("<=", 10.5, False),
    (">", 10.5, True), (">", 10.0, False), (">=", 10.0, True), (">=", 9.9, False),
    ("==", 10.0, True), ("==", 10, True), ("==", 9.0, False), ("!=", 9.0, True), ("!=", 10.0, False),
])
def test_comparisons(op, value, expected):
    assert spec(op=op).breaches(value) is expected


def test_bool_and_string_thresholds_compare_with_their_own_type_only():
    flag = spec(op="==", threshold=False)
    assert flag.breaches(False) is True and flag.breaches(True) is False
    assert flag.breaches(0) is None and flag.breaches(np.bool_(False)) is True
    text = spec(op="!=", threshold="OK")
    assert text.breaches("FAILED") is True and text.breaches("OK") is False and text.breaches(1.0) is None
    number = spec()
    assert number.breaches(True) is None and number.breaches("11") is None
    assert number.breaches(np.float32(11.0)) is True and number.breaches(math.inf) is True


@pytest.mark.parametrize(("kw", "fragment"), [
    ({"op": "=>"}, "comparison '=>'"),
    ({"threshold": math.nan}, "NaN"),
    ({"persistence": 0}, "persistence 0"),
    ({"persistence": True}, "persistence True"),
    ({"stale_after_s": 0.0}, "stale_after_s"),
    ({"stale_after_s": math.inf}, "stale_after_s"),
    ({"op": "<", "threshold": True}, "needs a numeric threshold"),
    ({"op": ">=", "threshold": "x"}, "needs a numeric threshold"),
    ({"channel": "novalue"}, "channel 'novalue'"),
    ({"name": "bad name"}, "identifiers"),
])
def test_impossible_specs_are_refused(kw, fragment):
    with pytest.raises(ValueError) as info:
        spec(**kw)
    assert fragment in str(info.value)


def _model(samples: list[float | None], persistence: int) -> WatchResult:
    """Reference: ERROR if the last sample is NaN (None); TRUE if the trailing run of breaches is long
    enough."""
    if not samples:
        return WatchResult.FALSE
    if samples[-1] is None:
        return WatchResult.ERROR
    run = 0
    for s in reversed(samples):
        if s is None or s <= 10.0:
            break
        run += 1
    return WatchResult.TRUE if run >= persistence else WatchResult.FALSE


@given(st.integers(1, 6), st.lists(st.one_of(st.floats(0, 20, allow_nan=False), st.none()), max_size=60))
def test_persistence_true_iff_last_n_samples_all_breached(persistence, values):
    wp = Watchpoint(spec(persistence=persistence))
    seen: list[float | None] = []
    for i, v in enumerate(values):
        seen.append(v)
        result = wp.sample(math.nan if v is None else v, 0.1 * i)
        assert result is _model(seen, persistence)
        assert wp.evaluate(0.1 * i) is result


@given(st.integers(1, 8), st.integers(0, 5))
def test_true_after_exactly_n_consecutive_breaches_and_reset_by_one_good_sample(persistence, prefix):
    wp = Watchpoint(spec(persistence=persistence))
    for i in range(prefix):
        wp.sample(5.0, i)
    t = prefix
    for k in range(1, persistence + 1):
        result = wp.sample(11.0, t)
        t += 1
        assert result is (WatchResult.TRUE if k == persistence else WatchResult.FALSE)
        assert wp.stats.consecutive == k
    assert wp.sample(10.0, t) is WatchResult.FALSE
    assert wp.stats.consecutive == 0
    if persistence > 1:
        assert wp.sample(11.0, t + 1) is WatchResult.FALSE


@given(st.floats(0.05, 5.0), st.floats(0.0, 3.0),
       st.lists(st.floats(0.0, 20.0), max_size=20), st.floats(0.0, 25.0))
def test_stale_iff_no_sample_within_age(age, armed, times, now):
    times = sorted(t for t in times if t <= now)
    wp = Watchpoint(spec(stale_after_s=age), armed_s=armed)
    for t in times:
        wp.sample(5.0, t)
    result = wp.evaluate(now)
    recent = any(now - t <= age for t in times) or (not times and now - armed <= age)
    assert (result is WatchResult.STALE) is (not recent)
    if recent:
        assert result is WatchResult.FALSE


def test_stale_clears_on_the_next_sample_and_staleness_needs_an_age():
    wp = Watchpoint(spec(stale_after_s=0.5))
    wp.sample(11.0, 0.0)
    assert wp.evaluate(0.5) is WatchResult.TRUE
    assert wp.evaluate(0.51) is WatchResult.STALE
    assert wp.sample(11.0, 0.6) is WatchResult.TRUE
    ageless = Watchpoint(spec())
    assert ageless.evaluate(1e6) is WatchResult.FALSE


def test_statistics_count_transitions_and_reset_keeps_state():
    wp = Watchpoint(spec(stale_after_s=1.0))
    wp.sample(11.0, 0.0)
    wp.sample(math.nan, 0.1)
    wp.sample(12.0, 0.2)
    wp.evaluate(2.0)
    s = wp.stats
    assert s.samples == 3 and s.errors == 1 and s.evaluations == 1
    assert dict(s.transitions) == {"FALSE->TRUE": 1, "TRUE->ERROR": 1, "ERROR->TRUE": 1, "TRUE->STALE": 1}
    assert s.last_value == 12.0 and s.last_sample_s == 0.2 and s.consecutive == 1
    wp.reset_stats()
    assert s.samples == 0 and not s.transitions and s.result is WatchResult.STALE and s.last_value == 12.0
    assert "comp.value=12.0" in wp.explain() and "STALE" in wp.explain()

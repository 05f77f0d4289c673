"""Time-to-contact stop logic and the balance strategy's steering sign."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from components.safeguard.flow_monitor import TtcMonitor, balance_steer, free_space_steer


def feed(monitor: TtcMonitor, values: list[float], *, forward: bool = True, valid: float = 0.8) -> list[float]:
    return [monitor.add(0.1 * i, v, valid_fraction=valid, approaching_possible=forward) for i, v in enumerate(values)]


def test_short_ttc_needs_two_frames_to_count() -> None:
    monitor = TtcMonitor(window_s=0.5, confirm_frames=2)
    confirmed = feed(monitor, [30.0, 2.0, 30.0, 30.0])
    assert confirmed == [math.inf, 30.0, 30.0, 30.0]
    assert monitor.min_ttc(0.3) == 30.0


def test_confirmed_short_ttc_is_held_for_the_window() -> None:
    monitor = TtcMonitor(window_s=0.5, confirm_frames=2)
    feed(monitor, [30.0, 2.5, 2.0, 30.0, 30.0])
    assert monitor.min_ttc(0.4) == 2.5
    assert monitor.min_ttc(0.65) == 2.5, "confirmed at t = 0.2 s, held for the 0.5 s window"
    assert monitor.min_ttc(0.71) == 30.0


def test_no_approach_when_not_driving_forward_or_flow_is_poor() -> None:
    monitor = TtcMonitor(confirm_frames=1)
    assert feed(monitor, [1.0, 1.0], forward=False) == [math.inf, math.inf]
    assert feed(TtcMonitor(confirm_frames=1), [1.0], valid=0.05) == [math.inf]
    assert feed(TtcMonitor(confirm_frames=1), [math.nan, -3.0]) == [math.inf, math.inf]


def test_a_confirmed_time_to_contact_must_close_as_time_passes() -> None:
    closing = TtcMonitor(confirm_frames=2, min_closing=0.5)
    assert feed(closing, [3.0, 2.9]) == [math.inf, 3.0], "fell by 0.1 s in 0.1 s: tau-dot = -1"
    assert feed(TtcMonitor(confirm_frames=2, min_closing=0.5), [3.0, 2.96]) == [math.inf, math.inf], "too slow"
    assert feed(TtcMonitor(confirm_frames=2, min_closing=0.5), [3.0, 3.2]) == [math.inf, math.inf], "receding"
    assert feed(TtcMonitor(confirm_frames=2), [3.0, 3.0]) == [math.inf, 3.0], "min_closing 0: no such test"
    with pytest.raises(ValueError, match="min_closing"):
        TtcMonitor(min_closing=1.5)


@given(st.lists(st.floats(0.0, 2.0), min_size=3, max_size=3), st.floats(0.5, 20.0), st.floats(0.1, 1.0))
def test_steady_closing_is_confirmed_at_its_largest_value(drops: list[float], start: float, rate: float) -> None:
    """Taus falling by at least `rate` x dt are confirmed as the oldest of the run; one that rises is not."""
    monitor = TtcMonitor(confirm_frames=3, window_s=0.0, min_closing=rate)
    taus = [start + 10.0]
    for drop in drops:
        taus.append(taus[-1] - rate * 0.1 - drop)
    confirmed = feed(monitor, taus)
    assert confirmed[3] == taus[1]
    rising = TtcMonitor(confirm_frames=3, window_s=0.0, min_closing=rate)
    assert feed(rising, [taus[0], taus[2], taus[1], taus[3]])[2] == math.inf


def test_empty_monitor_reports_inf() -> None:
    assert TtcMonitor().min_ttc(5.0) == math.inf


def test_balance_steers_away_from_the_side_with_more_flow() -> None:
    assert balance_steer(0.5) > 0, "more flow on the right: something near on the right: steer left"
    assert balance_steer(-0.5) < 0
    assert balance_steer(0.05, deadband=0.1) == 0.0
    assert balance_steer(math.nan) == 0.0


@given(st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.0, 5.0), st.floats(0.0, 0.9))
def test_balance_steer_is_bounded_odd_and_monotone(a: float, b: float, gain: float, deadband: float) -> None:
    low, high = sorted((a, b))
    steer_low = balance_steer(low, gain=gain, deadband=deadband)
    steer_high = balance_steer(high, gain=gain, deadband=deadband)
    assert 0.0 <= steer_low <= steer_high <= 1.0
    assert balance_steer(-high, gain=gain, deadband=deadband) == pytest.approx(-steer_high)


def test_free_space_steer_leans_to_the_freer_side() -> None:
    arcs = [-0.5, -0.25, 0.0, 0.25, 0.5]
    assert free_space_steer(arcs, [0.2, 0.3, 0.5, 3.0, 3.0]) > 0
    assert free_space_steer(arcs, [3.0, 3.0, 0.5, 0.3, 0.2]) < 0
    assert free_space_steer([0.0], [1.0]) == 0.0


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="confirm_frames"):
        TtcMonitor(confirm_frames=0)
    with pytest.raises(ValueError, match="window_s"):
        TtcMonitor(window_s=math.inf)

"""Offline breach replay: when an actionpoint's trip expression held on stamped samples."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fdir import config
from fdir.breach import breach_time, channels_of, single_actionpoint_table

TABLE = config.loads("""
[[watchpoints]]
name = "hot"
channel = "heater.temp"
op = ">"
threshold = 50.0
persistence = 3

[[watchpoints]]
name = "on"
channel = "heater.power"
op = "=="
threshold = true

[[actionpoints]]
name = "overheat"
expression = "hot and on"
fault_kind = "overheat"
response = "stop"
state = "passive"
hold_s = 2.0
""", source="<t>")


def frames(temps: list[float], *, power: bool = True, dt: float = 0.1) -> list[tuple[float, str, dict]]:
    return [(i * dt, "heater", {"temp": t, "power": power}) for i, t in enumerate(temps)]


def test_breach_is_the_sample_that_completes_the_persistence_and_raw_the_first_over_the_limit():
    samples = frames([20.0, 60.0, 60.0, 60.0, 60.0])
    assert breach_time(TABLE, "overheat", samples, after_s=0.0) == pytest.approx(0.3)
    assert breach_time(TABLE, "overheat", samples, after_s=0.0, raw=True) == pytest.approx(0.1)


def test_a_breach_before_after_s_counts_from_after_s_and_none_when_it_never_holds():
    samples = frames([60.0] * 10)
    assert breach_time(TABLE, "overheat", samples, after_s=0.5) == pytest.approx(0.5)
    assert breach_time(TABLE, "overheat", frames([60.0] * 10, power=False), after_s=0.0) is None


@given(st.lists(st.floats(0.0, 100.0), min_size=1, max_size=40))
def test_raw_breach_is_never_later_than_the_persistent_one(temps):
    samples = frames(temps)
    persistent = breach_time(TABLE, "overheat", samples, after_s=0.0)
    raw = breach_time(TABLE, "overheat", samples, after_s=0.0, raw=True)
    if persistent is not None:
        assert raw is not None and raw <= persistent
    first_hot = next((i for i, t in enumerate(temps) if t > 50.0), None)
    assert raw == (None if first_hot is None else pytest.approx(0.1 * first_hot))


def test_single_actionpoint_table_keeps_only_what_the_trip_expression_reads():
    reduced = single_actionpoint_table(config.load("default"), "obstacle_stop", raw=True)
    assert [a.name for a in reduced.actionpoints] == ["obstacle_stop"] and reduced.health is None
    assert {w.name for w in reduced.watchpoints} == {"obstacle_close", "rover_driving"}
    assert all(w.persistence == 1 and w.stale_after_s is None for w in reduced.watchpoints)
    assert channels_of(config.load("default"), "imu_bias_stop") == {"imu_check.yaw_inconsistency",
                                                                     "imu_check.rest_inconsistency"}
    assert channels_of(TABLE, "nosuch") == set()
    with pytest.raises(ValueError, match="no actionpoint 'nosuch'"):
        single_actionpoint_table(TABLE, "nosuch")

"""Actionpoints (three-valued logic, rising edges, states, clear conditions) and response priority."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fdir import config
from fdir.actionpoints import Actionpoint, ActionpointSpec, ApState
from fdir.engine import FdirEngine, UnknownName
from fdir.expressions import Truth
from fdir.responses import DecisionKind, Response, ResponseManager
from fdir.watchpoints import WatchResult

R = WatchResult


def ap(expression: str, **kw) -> Actionpoint:
    return Actionpoint(ActionpointSpec(name="ap", expression=expression, fault_kind="test_fault",
                                       response=Response.STOP, **kw))


def test_stale_and_error_are_unknown_by_default_so_negation_does_not_trip():
    point = ap("not imu_ok")
    assert point.evaluate({"imu_ok": R.STALE}.__getitem__) is False
    assert point.stats.last_result is Truth.UNKNOWN
    assert point.evaluate({"imu_ok": R.ERROR}.__getitem__) is False
    assert point.evaluate({"imu_ok": R.FALSE}.__getitem__) is True


@pytest.mark.parametrize(("stale_is", "expected"), [("true", True), ("false", False), ("unknown", False)])
def test_stale_is_maps_stale_watchpoints(stale_is, expected):
    point = ap("cam_bad", stale_is=stale_is)
    assert point.evaluate({"cam_bad": R.STALE}.__getitem__) is expected


def test_unknown_is_absorbed_where_kleene_says_so():
    lookup = {"a": R.TRUE, "b": R.STALE, "c": R.FALSE}.__getitem__
    assert ap("a or b").evaluate(lookup) is True
    assert ap("c and b").evaluate(lookup) is False and ap("c and b").stats.last_result is Truth.FALSE
    point = ap("a and b")
    assert point.evaluate(lookup) is False and point.stats.last_result is Truth.UNKNOWN
    assert ap("a and b", error_is="true", stale_is="true").evaluate(lookup) is True


def test_trips_are_rising_edges_and_disabled_does_not_evaluate():
    point = ap("x")
    results = [R.TRUE, R.TRUE, R.FALSE, R.TRUE, R.STALE, R.TRUE]
    edges = [point.evaluate({"x": r}.__getitem__) for r in results]
    assert edges == [True, False, False, True, False, True]
    assert point.stats.trips == 3 and point.stats.evaluations == 6
    point.state = ApState.DISABLED
    assert point.evaluate({"x": R.FALSE}.__getitem__) is False and point.stats.evaluations == 6


@pytest.mark.parametrize(("kw", "fragment"), [
    ({"expression": "a and"}, "expression:"),
    ({"clear": "(b"}, "clear:"),
    ({"stale_is": "maybe"}, "stale_is 'maybe'"),
    ({"hold_s": -1.0}, "hold_s"),
    ({"fault_kind": "Bad Kind"}, "fault_kind"),
    ({"response": Response.NONE}, "response 'none'"),
])
def test_bad_actionpoint_specs(kw, fragment):
    base = {"name": "ap", "expression": "a", "fault_kind": "k", "response": Response.STOP}
    base.update(kw)
    with pytest.raises(ValueError) as info:
        ActionpointSpec(**base)
    assert fragment in str(info.value)


# -- response manager ----------------------------------------------------------------------------------

def test_most_severe_wins_and_lower_ones_stay_latched():
    m = ResponseManager()
    d = m.trip("cam", "stereo_camera_failure", Response.DEGRADE, "cam bad", 1.0)
    assert [x.kind for x in d] == [DecisionKind.TRIP, DecisionKind.ESCALATE]
    d = m.trip("tilt", "excessive_tilt", Response.STOP, "tilt 30", 2.0)
    assert m.level is Response.STOP and d[-1].kind is DecisionKind.ESCALATE
    assert d[-1].previous is Response.DEGRADE
    assert [x.kind for x in m.trip("warn", "w", Response.WARN, "w", 3.0)] == [DecisionKind.TRIP]
    assert m.level is Response.STOP
    d = m.clear("tilt", by="ground", now_s=4.0)
    assert [x.kind for x in d] == [DecisionKind.CLEAR, DecisionKind.DEESCALATE]
    assert d[1].response is Response.DEGRADE and d[1].actionpoint == "cam" and d[1].cause == "cam bad"
    assert m.level is Response.DEGRADE


def test_ties_go_to_the_earliest_trip_and_retrip_is_a_no_op():
    m = ResponseManager()
    m.trip("a", "k", Response.STOP, "first", 1.0)
    assert m.trip("b", "k", Response.STOP, "second", 2.0)[-1].kind is DecisionKind.TRIP
    w = m.winner()
    assert w is not None and w.actionpoint == "a"
    assert m.trip("a", "k", Response.STOP, "again", 3.0) == []
    assert m.clear("nope", by="ground", now_s=3.0) == []


def test_hold_then_act():
    m = ResponseManager()
    d = m.trip("cam", "frozen_camera", Response.SAFE_MODE, "frozen", 10.0, hold_s=2.0)
    assert d[0].response is Response.HOLD and m.level is Response.HOLD
    assert m.tick(11.9) == []
    d = m.tick(12.0)
    assert [x.kind for x in d] == [DecisionKind.ACT, DecisionKind.ESCALATE]
    assert d[0].previous is Response.HOLD and d[0].response is Response.SAFE_MODE and "frozen" in d[0].cause
    assert m.level is Response.SAFE_MODE and m.tick(20.0) == []


def test_clear_by_response_label():
    m = ResponseManager()
    m.trip("a", "k", Response.STOP, "a", 1.0)
    m.trip("b", "k", Response.STOP, "b", 1.0)
    m.trip("c", "k", Response.WARN, "c", 1.0)
    d = m.clear_response(Response.STOP, by="ground", now_s=2.0)
    assert {x.actionpoint for x in d if x.kind is DecisionKind.CLEAR} == {"a", "b"}
    assert m.level is Response.WARN


@given(st.lists(st.tuples(st.sampled_from("abcde"), st.sampled_from(list(Response)[1:]), st.booleans()),
                max_size=40))
def test_winner_is_always_the_most_severe_active(ops):
    m = ResponseManager()
    model: dict[str, Response] = {}
    level = Response.NONE
    for t, (name, response, trip) in enumerate(ops):
        if trip:
            decisions = m.trip(name, "k", response, f"cause {name}", float(t))
            model.setdefault(name, response)
        else:
            decisions = m.clear(name, by="ground", now_s=float(t))
            model.pop(name, None)
        expected = max(model.values(), default=Response.NONE)
        assert m.level is expected
        changes = [d for d in decisions if d.kind in (DecisionKind.ESCALATE, DecisionKind.DEESCALATE)]
        assert bool(changes) is (expected != level)
        if changes:
            assert changes[-1].response is expected and changes[-1].previous is level
        level = expected


# -- engine: clear conditions, ground clear, causes -------------------------------------------------------

TABLE = """
[health]
enabled = false

[[watchpoints]]
name = "tilt_high"
channel = "guidance.tilt_deg"
op = ">"
threshold = 25.0

[[watchpoints]]
name = "tilt_low"
channel = "guidance.tilt_deg"
op = "<"
threshold = 20.0
persistence = 2

[[watchpoints]]
name = "cam_bad"
channel = "camera.left_ok"
op = "=="
threshold = false

[[actionpoints]]
name = "tilt_stop"
expression = "tilt_high"
fault_kind = "excessive_tilt"
response = "stop"
clear = "tilt_low"

[[actionpoints]]
name = "cam_degrade"
expression = "cam_bad"
fault_kind = "stereo_camera_failure"
response = "degrade"
clear = "ground"

[[actionpoints]]
name = "misconfigured"
expression = "tilt_high"
fault_kind = "excessive_tilt"
response = "warn"
clear = "tilt_high"
"""


def engine() -> FdirEngine:
    return FdirEngine(config.loads(TABLE))


def test_clears_only_on_its_clear_condition_with_hysteresis():
    e = engine()
    e.take_frame("guidance", {"tilt_deg": 30.0}, 0.0)
    d = e.evaluate(0.0)
    trip = next(x for x in d if x.kind is DecisionKind.TRIP and x.actionpoint == "tilt_stop")
    assert "guidance.tilt_deg=30.0" in trip.cause and "tilt_high=TRUE" in trip.cause
    assert e.responses.level is Response.STOP
    e.take_frame("guidance", {"tilt_deg": 22.0}, 0.1)
    assert not any(x.kind is DecisionKind.CLEAR and x.actionpoint == "tilt_stop" for x in e.evaluate(0.1))
    e.take_frame("guidance", {"tilt_deg": 19.0}, 0.2)
    assert not any(x.actionpoint == "tilt_stop" for x in e.evaluate(0.2))
    e.take_frame("guidance", {"tilt_deg": 19.0}, 0.3)
    clear = [x for x in e.evaluate(0.3) if x.kind is DecisionKind.CLEAR]
    assert [x.actionpoint for x in clear] == ["tilt_stop"] and clear[0].by == "condition"
    assert "tilt_low=TRUE" in clear[0].cause


def test_a_clear_condition_never_clears_while_the_trip_expression_is_true():
    e = engine()
    for i in range(5):
        e.take_frame("guidance", {"tilt_deg": 30.0}, i * 0.1)
        e.evaluate(i * 0.1)
    assert e.responses.is_active("misconfigured")


def test_ground_clear_and_rearm_after_the_condition_went_away():
    e = engine()
    e.take_frame("camera", {"left_ok": False}, 0.0)
    e.evaluate(0.0)
    assert e.responses.is_active("cam_degrade")
    e.take_frame("camera", {"left_ok": True}, 0.1)
    e.evaluate(0.1)
    assert e.responses.is_active("cam_degrade")
    d = e.clear("cam_degrade", 0.2)
    assert d[0].kind is DecisionKind.CLEAR and d[0].by == "ground"
    with pytest.raises(UnknownName, match="'cam_degrade' has no active response"):
        e.clear("cam_degrade", 0.2)
    with pytest.raises(UnknownName, match="'no_such_thing' is neither an actionpoint"):
        e.clear("no_such_thing", 0.2)
    e.take_frame("camera", {"left_ok": False}, 0.3)
    assert any(x.kind is DecisionKind.TRIP for x in e.evaluate(0.3))


def test_ground_clear_while_still_true_does_not_retrip_until_it_rearms():
    e = engine()
    e.take_frame("camera", {"left_ok": False}, 0.0)
    e.evaluate(0.0)
    e.clear("degrade", 0.1)
    e.take_frame("camera", {"left_ok": False}, 0.2)
    assert e.evaluate(0.2) == [] and not e.responses.is_active("cam_degrade")


def test_passive_reports_without_acting_and_set_state_releases():
    e = engine()
    e.set_state("cam_degrade", ApState.PASSIVE, 0.0)
    e.take_frame("camera", {"left_ok": False}, 0.0)
    d = e.evaluate(0.0)
    assert [x.kind for x in d] == [DecisionKind.PASSIVE_TRIP] and "would trigger degrade" in d[0].cause
    assert e.responses.level is Response.NONE and e.actionpoints["cam_degrade"].stats.trips == 1
    e.set_state("cam_degrade", ApState.ACTIVE, 0.1)
    e.take_frame("camera", {"left_ok": False}, 0.1)
    assert e.evaluate(0.1)[0].kind is DecisionKind.TRIP
    d = e.set_state("cam_degrade", ApState.DISABLED, 0.2)
    assert d[0].kind is DecisionKind.CLEAR and d[0].by == "state"
    with pytest.raises(UnknownName, match="no actionpoint 'nope'"):
        e.set_state("nope", ApState.ACTIVE, 0.2)

"""The run verdict as a pure function of the summary (fsw.verdict): which summaries pass, which fail and
why, and which exit code says so."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fsw.verdict import EXIT_FAILED, EXIT_PASSED, run_verdict, signal_exit_code


def passing(**changes: Any) -> dict[str, Any]:
    """A summary of a goal scenario that reached its goal with nothing failed, then `changes`."""
    summary: dict[str, Any] = {
        "sim_time_s": 42.0, "has_goal": True, "goal_reached": True, "goal_distance_m": 0.1,
        "outcome": "goal_reached", "stop_reason": "mission over: goal_reached", "collisions": 0,
        "collision_log": [], "stops": [], "signal": None, "recording": True,
        "messages_published": 1000, "messages_excluded": 10, "messages_logged": 990, "messages_lost": 0,
        "recorder_failure": None, "recorder_errors": {},
        "components": {"loc": {"state": "OK", "restarts": 0, "last_error": None},
                       "cam": {"state": "DISABLED", "restarts": 0, "last_error": None}},
    }
    summary.update(changes)
    return summary


def test_a_goal_reached_with_nothing_failed_passes_with_exit_0():
    verdict = run_verdict(passing())
    assert verdict.passed and verdict.exit_code == EXIT_PASSED
    assert verdict.line() == "PASSED: goal reached"


def test_a_run_without_a_goal_passes_when_it_runs_to_its_end():
    verdict = run_verdict(passing(has_goal=False, goal_reached=False, outcome="", stop_reason=None))
    assert verdict.passed and verdict.line() == "PASSED: ran to its end (42.0 s, no goal)"


def test_a_run_without_a_goal_that_stops_early_fails():
    verdict = run_verdict(passing(has_goal=False, goal_reached=False, stop_reason="mission over: stuck"))
    assert not verdict.passed and verdict.reasons == ("stopped before its end: mission over: stuck",)


def test_a_collision_fails_and_names_the_rock():
    log = [{"t": 12.25, "rock_x": 3.0, "rock_y": -1.5, "rock_diameter": 0.5, "rock_height": 0.4, "x": 2.6, "y": -1.5}]
    verdict = run_verdict(passing(collisions=1, collision_log=log))
    assert verdict.exit_code == EXIT_FAILED
    assert verdict.line() == "FAILED: collision with a 0.40 m rock at (3.0, -1.5) at 12.2 s"


def test_many_collisions_name_the_first_three_and_count_the_rest():
    log = [{"t": float(i), "rock_x": float(i), "rock_y": 0.0, "rock_height": 0.3} for i in range(5)]
    (reason,) = run_verdict(passing(collisions=5, collision_log=log)).reasons
    assert reason.endswith("at 2.0 s and 2 more") and reason.count("rock at") == 3


def test_a_safe_stop_before_the_goal_fails_and_says_who_stopped():
    stops = [{"t": 30.5, "reason": "obstacle ahead", "source": "fdir", "kind": "obstacle_in_path"}]
    verdict = run_verdict(passing(goal_reached=False, goal_distance_m=12.34, outcome="running", stops=stops,
                                  stop_reason=None))
    assert verdict.exit_code == EXIT_FAILED
    assert verdict.reasons == ("goal not reached (12.3 m from the goal, safe stop at 30.5 s by fdir: "
                               "obstacle_in_path, time limit 42.0 s)",)


def test_a_goal_stop_is_not_a_safe_stop():
    stops = [{"t": 40.0, "reason": "goal_reached: within 0.3 m", "source": "guidance", "kind": "goal_reached"}]
    assert run_verdict(passing(stops=stops)).passed


@pytest.mark.parametrize("state", ["FAILED", "INHIBITED"])
def test_a_component_left_failed_or_inhibited_fails(state):
    components = {"fdir": {"state": state, "restarts": 3, "last_error": "InjectedCrash: boom"}}
    verdict = run_verdict(passing(components=components))
    assert verdict.reasons == (f"component 'fdir' left {state} after 3 restarts (InjectedCrash: boom)",)


def test_a_message_published_and_not_logged_fails_and_names_the_recorder_errors():
    verdict = run_verdict(passing(messages_logged=989, messages_lost=1, recorder_errors={"encode": 1}))
    assert verdict.reasons == ("1 message published and not logged (recorder errors: encode 1)",)


def test_excluded_messages_are_not_missing_but_more_logged_than_published_is_a_failure():
    assert run_verdict(passing(messages_excluded=0, messages_logged=1000)).passed
    assert not run_verdict(passing(messages_logged=995)).passed


def test_loss_counted_by_the_recorder_fails_even_when_the_totals_agree():
    verdict = run_verdict(passing(messages_lost=2))
    assert verdict.reasons == ("recorder lost 2 messages",)


def test_a_recorder_failure_fails_and_names_the_path():
    failure = "telemetry /x/telemetry.mcap: [Errno 28] No space left on device"
    verdict = run_verdict(passing(recorder_failure=failure))
    assert verdict.reasons == (f"recorder failed: {failure}",)
    stopped = passing(has_goal=False, recorder_failure=failure, stop_reason=f"recorder failed: {failure}")
    assert run_verdict(stopped).reasons == (f"recorder failed: {failure}",)


def test_without_a_recorder_the_message_counts_are_not_judged():
    assert run_verdict(passing(recording=False, messages_logged=0)).passed


@pytest.mark.parametrize(("name", "code"), [("SIGINT", 130), ("SIGTERM", 143), ("SIGHUP", 129)])
def test_a_signal_fails_the_run_with_128_plus_its_number(name, code):
    verdict = run_verdict(passing(signal=name, goal_reached=False, outcome="running"))
    assert verdict.exit_code == code == signal_exit_code(name)
    assert verdict.reasons[0] == f"interrupted by {name} at 42.0 s"
    assert verdict.reasons[1].startswith("goal not reached")


def test_an_unknown_signal_name_is_refused():
    with pytest.raises(ValueError, match="'SIGNOPE' is not a signal name"):
        run_verdict(passing(signal="SIGNOPE"))


def test_a_stepping_part_is_not_judged_on_the_mission_but_on_its_components_and_lost_parts():
    summary = passing(has_goal=True, goal_reached=False, outcome="stuck", collisions=2)
    assert run_verdict(summary, mission=False).line() == "PASSED: part ran to its end (42.0 s)"
    assert run_verdict(passing(parts_lost=["flight"])).reasons == ("part 'flight' did not finish the run",)


FAILURES: dict[str, dict[str, Any]] = {
    "collision": {"collisions": 1},
    "goal": {"goal_reached": False, "outcome": "time_limit"},
    "component": {"components": {"loc": {"state": "FAILED", "restarts": 3}}},
    "unlogged": {"messages_logged": 900},
    "lost": {"messages_lost": 1},
    "recorder": {"recorder_failure": "telemetry /x: disk full"},
    "part": {"parts_lost": ["flight"]},
}
ONE_REASON = {"lost": "telemetry", "unlogged": "telemetry"}
"""Failures told in one reason: messages missing from the log, however they were counted."""


@given(st.sets(st.sampled_from(sorted(FAILURES))),
       st.one_of(st.none(), st.sampled_from(["SIGINT", "SIGTERM", "SIGHUP"])))
def test_the_verdict_fails_exactly_when_something_failed_and_the_code_follows(failures, signal_name):
    summary = passing(signal=signal_name)
    for name in failures:
        summary.update(FAILURES[name])
    verdict = run_verdict(summary)
    assert verdict.passed == (not failures and signal_name is None)
    assert (verdict.exit_code == EXIT_PASSED) == verdict.passed
    if signal_name is not None:
        assert verdict.exit_code == signal_exit_code(signal_name)
    elif failures:
        assert verdict.exit_code == EXIT_FAILED
    groups = {ONE_REASON.get(name, name) for name in failures}
    assert len(verdict.reasons) >= len(groups) + (signal_name is not None)
    assert all(reason and ";" not in reason for reason in verdict.reasons)
    assert verdict.as_dict() == {"passed": verdict.passed, "reasons": list(verdict.reasons)}


def test_a_goal_reached_stays_reached_when_the_rover_drives_on_past_it():
    assert run_verdict(passing(goal_reached=False, goal_distance_m=0.6, stop_reason=None)).passed

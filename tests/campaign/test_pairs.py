"""Fault pairs: drawn deterministically from the matrix's seed (never a fault with itself, never the same
pair twice, the second fault staggered), written into a scenario with both faults, judged (detected by
either fault, or tolerated: goal reached within 2 % of distance) and tabled."""

from __future__ import annotations

from math import comb
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st
from rich.console import Console

from fsw import campaign
from fsw.campaign import FaultCheck, FaultPair, PairPlan, RunBundle, RunSpec
from fsw.cli import UsageError, main
from hil_sim import scenario

KINDS = ["can_loss", "frozen_camera", "imu_bias_step", "stereo_camera_failure", "excessive_tilt"]
CAMPAIGNS = Path(campaign.__file__).parent / "campaigns"


def test_the_same_seed_draws_the_same_pairs_and_another_seed_other_ones():
    plan = PairPlan(seed=7, stagger_s=(1.0, 4.0))
    assert campaign.draw_pairs(KINDS, 6, plan) == campaign.draw_pairs(list(KINDS), 6, plan)
    assert campaign.draw_pairs(KINDS, 6, plan) != campaign.draw_pairs(KINDS, 6, PairPlan(seed=8, stagger_s=(1.0, 4.0)))


@given(n=st.integers(0, comb(len(KINDS), 2)), seed=st.integers(0, 2**32 - 1),
       low=st.floats(0.0, 5.0), width=st.floats(0.0, 5.0))
def test_drawn_pairs_are_distinct_never_self_and_staggered_within_the_range(n, seed, low, width):
    pairs = campaign.draw_pairs(KINDS, n, PairPlan(seed=seed, stagger_s=(low, low + width)))
    assert len(pairs) == n
    assert all(p.first != p.second and p.first in KINDS and p.second in KINDS for p in pairs)
    assert len({frozenset((p.first, p.second)) for p in pairs}) == n
    assert all(low - 0.005 <= p.stagger_s <= low + width + 0.005 for p in pairs)


def test_listed_pairs_come_first_in_their_order_and_are_not_drawn_again():
    plan = PairPlan(listed=(("imu_bias_step", "stereo_camera_failure"), ("can_loss", "frozen_camera")), seed=1)
    pairs = campaign.draw_pairs(KINDS, comb(len(KINDS), 2), plan)
    assert [(p.first, p.second) for p in pairs[:2]] == list(plan.listed)
    assert len({frozenset((p.first, p.second)) for p in pairs}) == len(pairs)


def test_more_pairs_than_the_kinds_make_is_refused():
    with pytest.raises(UsageError, match="3 fault kinds make only 3 different pairs"):
        campaign.draw_pairs(KINDS[:3], 4)


@pytest.mark.parametrize(("table", "message"), [
    ({"list": [["can_loss", "can_loss"]]}, "two different faults, got 'can_loss' twice"),
    ({"list": [["can_loss", "nosuch"]]}, "unknown fault kinds nosuch"),
    ({"list": [["can_loss", "frozen_camera"], ["frozen_camera", "can_loss"]]}, "listed twice"),
    ({"stagger_s": [3.0, 1.0]}, "stagger_s: a number >= 0 or a range"),
    ({"stagger_s": -1.0}, "stagger_s: a number >= 0 or a range"),
    ({"seed": -2}, "seed: an integer >= 0"),
    ({"draw": 3}, "unknown keys draw"),
])
def test_bad_pairs_tables_are_refused_with_the_key(table, message):
    faults: dict[str, dict[str, Any]] = {k: {"start_s": 1.0} for k in KINDS}
    with pytest.raises(UsageError, match=message):
        campaign.load_pair_plan("m.toml: pairs", table, faults)


def test_the_matrix_pairs_table_is_read(tmp_path):
    matrix = tmp_path / "m.toml"
    matrix.write_text('[faults.a]\nstart_s = 1.0\n[faults.b]\nstart_s = 1.0\n'
                      '[pairs]\nseed = 4\nstagger_s = 2.5\nlist = [["b", "a"]]\n')
    assert campaign.load_matrix(str(matrix)).pairs == PairPlan((("b", "a"),), 4, (2.5, 2.5))


def test_the_second_fault_starts_staggered_and_keeps_its_length():
    first = {"start_s": 4.0, "end_s": 10.0}
    second = {"start_s": 4.0, "end_s": 6.0, "params": {"rate": 1.0}}
    assert campaign.staggered(first, second, 2.5) == {"start_s": 6.5, "end_s": 8.5, "params": {"rate": 1.0}}
    assert campaign.staggered(first, {"start_s": 4.0}, 1.0) == {"start_s": 5.0}


def test_a_pair_scenario_holds_both_faults_with_their_own_ids(tmp_path):
    matrix = campaign.load_matrix(str(CAMPAIGNS / "full.toml"))
    pair = FaultPair("imu_bias_step", "can_loss", 3.0)
    s = scenario.load(campaign.pair_variant(CAMPAIGNS / "drive.toml", pair, matrix, tmp_path))
    assert [(f.kind, f.id, f.start_s, f.end_s) for f in s.faults] == [
        ("imu_bias_step", "campaign-imu_bias_step", 4.0, None), ("can_loss", "campaign-can_loss", 7.0, 13.0)]
    assert s.name == "drive+imu_bias_step+can_loss"


def summary(detections: list[dict[str, Any]], *, goal: bool = False, error_pct: float = 5.0) -> dict[str, Any]:
    return {"faults_injected": [{"kind": "imu_bias_step", "start_s": 4.0}, {"kind": "frozen_camera", "start_s": 7.0}],
            "detections": detections, "goal_reached": goal, "has_goal": True, "position_error_pct": error_pct,
            "outcome": "goal_reached" if goal else "running", "collisions": 0, "messages_published": 10,
            "messages_logged": 10, "messages_excluded": 0, "sim_time_s": 20.0, "distance_m": 3.0}


SPEC = RunSpec("imu_bias_step+frozen_camera", 1, RunBundle(b"", b""), 20.0,
               (FaultCheck("imu_bias_step", ("warn", "stop")), FaultCheck("frozen_camera", ("degrade",))))


def test_a_pair_is_detected_by_the_earliest_detection_of_either_fault():
    record = campaign.judge_pair(SPEC, summary([
        {"t": 7.5, "fault_kind": "frozen_camera", "monitor": "camera_frozen", "response": "degrade"},
        {"t": 9.0, "fault_kind": "imu_bias_step", "monitor": "imu_bias_stop", "response": "stop"}]), 1.0,
        campaign.RunTiming(control_hz=10.0, frame_hz=1.0))
    assert record["detected"] and record["detected_by"] == "frozen_camera" and record["answered"]
    assert record["latency_s"] == pytest.approx(0.5) and record["latency_cycles"] == pytest.approx(5.0)
    assert record["response"] == "degrade" and record["response_ok"] and record["stagger_s"] == pytest.approx(3.0)
    assert [f["detected"] for f in record["faults"]] == [True, True]
    assert record["faults"][0]["latency_s"] == pytest.approx(5.0)


def test_a_detection_before_a_fault_started_does_not_count_for_it():
    record = campaign.judge_pair(SPEC, summary([
        {"t": 5.0, "fault_kind": "frozen_camera", "monitor": "camera_frozen", "response": "degrade"}]), 1.0)
    assert not record["detected"] and not record["answered"] and record["detected_by"] is None


@pytest.mark.parametrize(("goal", "error_pct", "tolerated"), [(True, 1.9, True), (True, 2.1, False),
                                                              (False, 0.5, False)])
def test_an_undetected_pair_is_tolerated_only_with_the_goal_reached_within_2_percent(goal, error_pct, tolerated):
    record = campaign.judge_pair(SPEC, summary([], goal=goal, error_pct=error_pct), 1.0)
    assert not record["detected"] and record["tolerated"] is tolerated and record["answered"] is tolerated


def test_the_pair_table_reports_each_pair():
    stopped = {**summary([{"t": 4.8, "fault_kind": "imu_bias_step", "monitor": "imu_bias_stop", "response": "stop"}]),
               "stops": [{"t": 4.8, "kind": "imu_bias_step", "source": "fdir", "reason": "stop by imu_bias_stop"}]}
    detected = campaign.judge_pair(SPEC, stopped, 1.0)
    missed = campaign.judge_pair(replace_seed(SPEC, 2), summary([], goal=True, error_pct=3.0), 1.0)
    rows = campaign.aggregate_pairs([detected, missed])
    assert len(rows) == 1
    row = rows[0]
    assert (row["runs"], row["detection_rate"], row["tolerated_rate"], row["answered_rate"]) == (2, 0.5, 0.0, 0.5)
    assert row["detected_by"] == ["imu_bias_step"] and row["responses"] == ["stop"] and row["max_error_pct"] == 3.0
    assert row["stops"] == ["imu_bias_step"]
    assert not campaign.pairs_ok(rows)
    console = Console(record=True, width=300)
    campaign.print_pair_table(rows, console)
    text = console.export_text()
    assert "imu_bias_step" in text and "imu_bias_step + frozen_camera (+3)" in text and "50%" in text


def replace_seed(spec: RunSpec, seed: int) -> RunSpec:
    return RunSpec(spec.kind, seed, spec.bundle, spec.duration_s, spec.checks)


def test_too_many_pairs_is_a_usage_error_before_any_run(tmp_path, capsys):
    matrix = tmp_path / "m.toml"
    matrix.write_text('[faults.imu_bias_step]\nstart_s = 1.0\n[faults.can_loss]\nstart_s = 1.0\n')
    assert main(["campaign", "--scenario", "flat", "--matrix", str(matrix), "--pairs", "2", "--out",
                 str(tmp_path / "c"), "--no-progress"]) == 2
    assert "--pairs: 2 pairs asked, but 2 fault kinds make only 1 different pairs" in capsys.readouterr().err


def test_a_matrix_entry_may_be_another_strength_of_a_scenario_fault_kind_and_is_found_by_its_id(tmp_path):
    matrix = campaign.load_matrix(str(CAMPAIGNS / "pairs.toml"))
    small = campaign.fault_check("imu_bias_small", matrix.faults["imu_bias_small"])
    assert (small.kind, small.fault_kind, small.fault_id) == (
        "imu_bias_small", "imu_bias_step", "campaign-imu_bias_small")
    pair = FaultPair("imu_bias_small", "imu_bias_step", 2.0)
    s = scenario.load(campaign.pair_variant(CAMPAIGNS / "drive.toml", pair, matrix, tmp_path))
    assert [(f.kind, f.id, f.start_s) for f in s.faults] == [("imu_bias_step", "campaign-imu_bias_small", 4.0),
                                                             ("imu_bias_step", "campaign-imu_bias_step", 6.0)]
    spec = RunSpec(pair.kind, 1, RunBundle(b"", b""), 20.0,
                   (small, campaign.fault_check("imu_bias_step", matrix.faults["imu_bias_step"])))
    record = campaign.judge_pair(spec, {
        **summary([{"t": 6.5, "fault_kind": "imu_bias_step", "monitor": "imu_bias_stop", "response": "stop"}]),
        "faults_injected": [{"id": "campaign-imu_bias_small", "kind": "imu_bias_step", "start_s": 4.0},
                            {"id": "campaign-imu_bias_step", "kind": "imu_bias_step", "start_s": 6.0}]}, 1.0)
    assert [f["start_s"] for f in record["faults"]] == [4.0, 6.0] and record["stagger_s"] == pytest.approx(2.0)
    assert record["faults"][1]["latency_s"] == pytest.approx(0.5)


def test_the_shipped_pairs_matrix_runs_its_listed_pairs_first():
    matrix = campaign.load_matrix(str(CAMPAIGNS / "pairs.toml"))
    pairs = campaign.draw_pairs(list(matrix.faults), 4, matrix.pairs)
    assert [(p.first, p.second) for p in pairs[:3]] == [("imu_bias_small", "stereo_camera_failure"),
                                                        ("can_loss", "frozen_camera"),
                                                        ("imu_bias_step", "stereo_camera_failure")]
    assert all(2.0 <= p.stagger_s <= 6.0 for p in pairs)

"""The simulator behind the bus: `fsw run --scenario flat` end to end (telemetry, images, truth, mission,
determinism), every fault kind announced and applied, collisions and the stuck rover ending a mission."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from components.open_loop import OpenLoopDriver
from fsw import deployment as deployment_mod
from fsw.cli import main
from fsw.msgs.core import ComponentFault
from fsw.msgs.foxglove import SceneUpdate
from fsw.msgs.mission import FaultStatus, MissionStatus
from fsw.runtime import System
from fsw.testing import ComponentHarness
from hil_sim import scenario
from hil_sim.faults import FAULT_KINDS
from hil_sim.simulator import Simulator


def payloads(mcap: Path) -> list[tuple[str, int, bytes]]:
    with mcap.open("rb") as f:
        reader = make_reader(f)
        return [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages(log_time_order=True)
                if c.metadata.get("nondeterministic") != "true"]


@pytest.fixture(scope="module")
def flat_runs(tmp_path_factory) -> list[Path]:
    base = tmp_path_factory.mktemp("flat")
    outs = []
    for name in ("a", "b"):
        out = base / name
        assert main(["run", "--scenario", "flat", "--deployment", "sil_open_loop", "--out", str(out),
                     "--no-progress"]) == 0
        outs.append(out)
    return outs


def test_flat_run_writes_images_truth_and_mission_status(flat_runs):
    out = flat_runs[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "flat" and summary["goal_reached"] is True
    assert summary["stop_reason"] == "mission over: goal_reached"
    assert summary["outcome"] == "goal_reached" and summary["collisions"] == 0
    assert 0.8 < summary["distance_m"] < 1.3 and summary["final_position_error_m"] is not None
    counts: dict[str, int] = {}
    images = []
    missions = []
    with (out / "telemetry.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/sim/mission":
                missions.append(json.loads(message.data))
            if channel.topic == "/truth/pose":
                assert schema.name == "foxglove.PoseInFrame"
        for _, _, _, decoded in reader.iter_decoded_messages(topics=["/sim/navcam/left/image"]):
            images.append(decoded)
    sim_s = summary["sim_time_s"]
    assert counts["/vehicle/imu"] == pytest.approx(100 * sim_s, abs=2)
    assert counts["/vehicle/wheels"] == pytest.approx(50 * sim_s, abs=2)
    assert counts["/vehicle/motors"] == pytest.approx(10 * sim_s, abs=2)
    assert counts["/sim/navcam/left/image"] == counts["/sim/navcam/right/image"] == pytest.approx(10 * sim_s, abs=2)
    assert counts["/truth/pose"] >= 10 * sim_s and counts["/truth/rocks"] == 1
    assert counts["/sim/navcam/left/calibration"] >= int(sim_s)
    assert counts["/vehicle/locomotion_cmd"] == pytest.approx(10 * sim_s, abs=2)
    first = images[0]
    assert (first.width, first.height, first.encoding, first.frame_id) == (256, 256, "mono8", "navcam_left")
    pixels = np.frombuffer(first.data, np.uint8)
    assert pixels.size == 256 * 256 and 30 < pixels.mean() < 220 and pixels.std() > 10
    assert missions[-1]["finished"] and missions[-1]["goal_reached"] and missions[-1]["outcome"] == "goal_reached"


def test_flat_run_is_deterministic_for_a_seed(flat_runs):
    a = payloads(flat_runs[0] / "telemetry.mcap")
    b = payloads(flat_runs[1] / "telemetry.mcap")
    assert len(a) > 1000
    assert a == b


def run_scenario(path: Path, *, seed: int | None = None, duration: float | None = None,
                 sim: dict[str, Any] | None = None) -> tuple[System, dict[str, Any], list[tuple[str, Any]]]:
    prepared = scenario.prepare_run(path, seed)
    prepared.overrides["sim"].update(sim or {})
    dep = deployment_mod.load(prepared.deployment_path, overrides=prepared.overrides)
    system = System(dep, seed=prepared.seed, out_dir=None)
    seen: list[tuple[str, Any]] = []
    system.bus.tap(lambda topic, msg: seen.append((topic, msg)))
    summary = system.run(duration if duration is not None else prepared.time_limit_s)
    system.close()
    return system, summary, seen


NO_CAMERAS = {"navcam_rate_hz": 0.0}

SMALL_WORLD = """
[scenario]
name = "{name}"
time_limit_s = {limit}
[world]
seed = 3
[world.terrain]
size_x_m = 20.0
center_x_m = 4.0
size_y_m = 16.0
relief_amplitude_m = 0.05
ridge_amplitude_m = 0.0
rock_abundance_k = 0.005
detail_size_px = 64
[goal]
x = 9.0
y = 0.0
"""


def test_different_seeds_give_different_noise_same_seed_same(tmp_path):
    path = tmp_path / "noise.toml"
    path.write_text(SMALL_WORLD.format(name="noise", limit=2.0))

    def imu(seed: int) -> list[tuple[float, ...]]:
        _, _, seen = run_scenario(path, seed=seed, sim=NO_CAMERAS)
        return [m.gyro for t, m in seen if t == "/vehicle/imu"]

    assert imu(1) == imu(1)
    assert imu(1) != imu(2)


FAULT_PLAN: list[tuple[str, str, str]] = [
    ("stereo_camera_failure", "left", "{ mode = \"no_frames\" }"),
    ("stereo_camera_failure", "right", "{ mode = \"black_frames\" }"),
    ("frozen_camera", "left", "{}"),
    ("image_noise", "right", "{ sigma_dn = 30.0 }"),
    ("dust", "both", "{ opacity = 0.7 }"),
    ("imu_bias_step", "", "{ gyro_rad_s = [0.0, 0.0, 0.5] }"),
    ("imu_dropout", "", "{}"),
    ("stuck_encoder", "FL", "{}"),
    ("motor_stall", "RR", "{}"),
    ("can_corruption", "", "{ rate = 1.0, direction = \"rx\" }"),
    ("can_loss", "", "{ rate = 1.0, direction = \"rx\" }"),
    ("bus_delay", "", "{ delay_s = 0.3, topics = \"cameras\" }"),
    ("bus_loss", "", "{ rate = 1.0 }"),
    ("component_crash", "open_loop", "{}"),
    ("component_hang", "open_loop", "{}"),
    ("cpu_overload", "open_loop", "{ factor = 3.0 }"),
    ("excessive_tilt", "", "{ roll_deg = 30.0, pitch_deg = 0.0, ramp_s = 0.1 }"),
    ("obstacle_in_path", "", "{ distance_m = 3.0, lateral_m = 3.0, diameter_m = 0.5, height_m = 0.4 }"),
]
START, SLOT, LENGTH = 1.0, 0.5, 0.4


def window(i: int) -> tuple[int, int]:
    start = START + SLOT * i
    return round(start * 1e9), round((start + LENGTH) * 1e9)


@pytest.fixture(scope="module")
def fault_run(tmp_path_factory):
    lines = [SMALL_WORLD.format(name="faults", limit=START + SLOT * len(FAULT_PLAN) + 0.5)
             .replace("[scenario]\n", '[scenario]\ndeployment = "sil_open_loop_test"\n')]  # it injects faults
    for i, (kind, target, params) in enumerate(FAULT_PLAN):
        start = START + SLOT * i
        lines.append(f"[[faults]]\nkind = \"{kind}\"\ntarget = \"{target}\"\nstart_s = {start}\n"
                     f"end_s = {start + LENGTH}\nparams = {params}\n")
    path = tmp_path_factory.mktemp("faults") / "faults.toml"
    path.write_text("\n".join(lines))
    return run_scenario(path, sim={"navcam_width": 48, "navcam_height": 48, "publish_depth": True,
                                   "loccam_rate_hz": 2.0, "loccam_width": 32, "loccam_height": 32})


def during(seen, topic: str, i: int) -> list[Any]:
    lo, hi = window(i)
    return [m for t, m in seen if t == topic and lo <= m.header.stamp_ns < hi]


def test_every_fault_kind_starts_and_ends_on_sim_faults(fault_run):
    _, summary, seen = fault_run
    statuses = [m for t, m in seen if t == "/sim/faults" and isinstance(m, FaultStatus)]
    assert {s.kind for s in statuses} == set(FAULT_KINDS)
    for i, (kind, _, _) in enumerate(FAULT_PLAN):
        mine = [s for s in statuses if s.fault_id == f"{kind}-{i}"]
        assert [s.active for s in mine] == [True, False], kind
        assert [s.header.stamp_ns for s in mine] == list(window(i)), kind
    injected = {f["kind"] for f in summary["faults_injected"]}
    assert injected == set(FAULT_KINDS)


def test_camera_faults_change_the_published_frames(fault_run):
    _, _, seen = fault_run
    assert during(seen, "/sim/navcam/left/image", 0) == [] and during(seen, "/sim/navcam/right/image", 0)
    assert all(not m.data.any() for m in during(seen, "/sim/navcam/right/image", 1))
    frozen = during(seen, "/sim/navcam/left/image", 2)
    assert len(frozen) >= 3 and all(np.array_equal(m.data, frozen[0].data) for m in frozen)
    normal = during(seen, "/sim/navcam/left/image", 3)
    dusty = during(seen, "/sim/navcam/left/image", 4)
    assert np.mean([m.data.std() for m in dusty]) < 0.6 * np.mean([m.data.std() for m in normal])
    delayed = during(seen, "/sim/navcam/left/image", 11)
    assert delayed and all(m.header.stamp_ns - m.timestamp.to_ns() == 300_000_000 for m in delayed)
    loccam = [m for t, m in seen if t == "/sim/loccam/right/image"]
    assert len(loccam) >= 15 and loccam[0].frame_id == "loccam_right" and loccam[0].data.shape == (32, 32)
    depth = [m for t, m in seen if t == "/truth/navcam/left/depth"]
    assert depth and depth[0].encoding == "32FC1" and np.isfinite(depth[0].data[-1]).all()


def test_imu_encoder_motor_and_bus_faults_reach_the_messages(fault_run):
    system, _, seen = fault_run
    biased = during(seen, "/vehicle/imu", 5)
    assert np.mean([m.gyro[2] for m in biased]) == pytest.approx(0.5, abs=0.05)
    assert during(seen, "/vehicle/imu", 6) == []
    stuck = [m.positions_rad[0] for m in during(seen, "/vehicle/wheels", 7)]
    assert len(stuck) >= 15 and len(set(stuck)) == 1
    assert all(m.stalled[5] for m in during(seen, "/vehicle/motors", 8))
    sim = system.scheduler.runners["sim"].component
    assert isinstance(sim, Simulator) and sim.corrupted >= 30
    for topic in ("/vehicle/imu", "/vehicle/wheels", "/vehicle/steering", "/vehicle/motors"):
        assert during(seen, topic, 10) == [], topic
        assert during(seen, topic, 12) == [], topic
    captured_in_loss = [m for m in during(seen, "/sim/navcam/left/image", 12) if m.timestamp.to_ns() >= window(12)[0]]
    assert captured_in_loss == []     # (frames delayed by the previous fault still arrive)


def test_component_faults_go_to_the_scheduler_test_port(fault_run):
    _, summary, seen = fault_run
    port = [m for t, m in seen if t == "/sim/component_faults" and isinstance(m, ComponentFault)]
    assert [(m.component, m.kind, m.active) for m in port] == [
        ("open_loop", "crash", True), ("open_loop", "clear", False), ("open_loop", "hang", True),
        ("open_loop", "clear", False), ("open_loop", "slow", True), ("open_loop", "clear", False)]
    assert port[4].factor == 3.0
    assert summary["components"]["open_loop"]["failures"] >= 1
    assert summary["deadline_misses"] >= 1


def test_tilt_and_obstacle_faults_change_the_world(fault_run):
    system, _, seen = fault_run
    tilted = during(seen, "/truth/slip", 16)
    assert max(m.roll_deg for m in tilted) > 25.0
    accel_y = [m.accel[1] for m in during(seen, "/vehicle/imu", 16)]
    assert max(accel_y) > 1.5             # left side up: the specific force (up) leans towards +y
    scenes = [m for t, m in seen if t == "/truth/rocks" and isinstance(m, SceneUpdate)]
    assert len(scenes) == 2 and scenes[1].entities[0].id == "obstacle-obstacle_in_path-17"
    sim = system.scheduler.runners["sim"].component
    assert isinstance(sim, Simulator) and sim.terrain is not None
    assert any(abs(r.height - 0.4) < 1e-9 and abs(r.diameter - 0.5) < 1e-9 for r in sim.terrain.rocks)


def test_a_tall_rock_in_the_path_is_a_collision_and_the_stuck_rover_ends_the_mission(tmp_path):
    path = tmp_path / "wall.toml"
    path.write_text(SMALL_WORLD.format(name="wall", limit=60.0)
                    + "[[world.rocks]]\nx = 3.0\ny = 0.0\ndiameter_m = 0.8\nheight_m = 0.6\n")
    _, summary, seen = run_scenario(path, sim=NO_CAMERAS)
    assert summary["stop_reason"] == "mission over: stuck"
    assert summary["collisions"] == 1
    hit = summary["collision_log"][0]
    assert (hit["rock_x"], hit["rock_y"], hit["rock_height"]) == (3.0, 0.0, 0.6)
    final = [m for t, m in seen if t == "/sim/mission" and isinstance(m, MissionStatus)][-1]
    assert final.finished and final.outcome == "stuck" and final.collisions == 1
    assert summary["sim_time_s"] < 30.0


def test_open_loop_driver_dead_reckons_its_own_commands_onto_the_waypoints():
    h = ComponentHarness(OpenLoopDriver, rate_hz=10.0,
                         params={"start": [1.0, 0.0, 0.0], "waypoints": [[3.0, 0.0], [3.0, 2.0]],
                                 "speed_m_s": 0.2, "turn_rate_rad_s": 0.2, "start_delay_s": 0.0})
    h.run_for(40.0)
    cmds = h.outputs("cmd")
    modes = [c.mode for c in cmds]
    collapsed = [m for i, m in enumerate(modes) if i == 0 or m != modes[i - 1]]
    assert collapsed == ["drive", "point_turn", "drive", "stop"]
    assert sum(c.speed_m_s for c in cmds) * 0.1 == pytest.approx(4.0)
    assert sum(c.turn_rate_rad_s for c in cmds) * 0.1 == pytest.approx(math.pi / 2)
    pose = h.last("pose").pose
    assert (pose.position.x, pose.position.y) == (pytest.approx(3.0, abs=1e-6), pytest.approx(2.0, abs=1e-6))
    assert h.telemetry("phase")[-1] == "done" and h.events("plan_complete")


def navcam_frames(seen: list[tuple[str, Any]]) -> list[tuple[int, Any]]:
    """(publication index in the stream, Image) of the left NavCam frames."""
    return [(i, m) for i, (t, m) in enumerate(seen) if t == "/sim/navcam/left/image"]


def test_camera_latency_publishes_the_frame_rendered_at_capture_later_and_reproducibly(tmp_path):
    path = tmp_path / "latency.toml"
    path.write_text(SMALL_WORLD.format(name="latency", limit=4.0))
    cameras = {"navcam_rate_hz": 2.0, "navcam_width": 64, "navcam_height": 64}
    _, _, inline = run_scenario(path, sim=cameras)
    _, _, late = run_scenario(path, sim={**cameras, "camera_latency_s": 0.6})
    _, _, again = run_scenario(path, sim={**cameras, "camera_latency_s": 0.6})
    now = [m for _, m in navcam_frames(inline)]
    delayed = [m for _, m in navcam_frames(late)]
    assert len(now) == 8 and len(delayed) == 7, "the frame taken at 3.5 s is still in the camera at 4 s"
    for a, b in zip(now, delayed, strict=False):
        assert b.frame_index == a.frame_index and b.timestamp == a.timestamp, "stamped with its capture"
        assert b.header.stamp_ns - b.timestamp.to_ns() == 600_000_000, "published 0.6 s after it was taken"
        assert np.array_equal(b.data, a.data), "the same pose and noise: the same picture"
    assert [m.data.tobytes() for m in delayed] == [m.data.tobytes() for _, m in navcam_frames(again)]

"""A short stop-and-go drive through `fsw run` (the scenario long_stop_and_go, its first ~3 steps):
guidance stops after each 1 m, VO measures only frames taken at rest, the 1 m between stops converges."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from components.frames import rotation_from_quaternion
from components.visual_odometry.component import VisualOdometryParams, predicted_camera_motion
from fsw.cli import main
from fsw.msgs.foxglove import PoseInFrame
from fsw.msgs.nav import VisualMotion
from fsw.telemetry_file import TelemetryFile

pytestmark = pytest.mark.slow

NS = 1_000_000_000


def body_truth(out: Path) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """Stamps and (world-from-body rotation, position) of /truth/pose."""
    stamps, poses = [], []
    for _topic, _t, msg in TelemetryFile(out / "telemetry.mcap").iter_messages(["/truth/pose"]):
        assert isinstance(msg, PoseInFrame)
        p, q = msg.pose.position, msg.pose.orientation
        stamps.append(msg.timestamp.sec * NS + msg.timestamp.nsec)
        poses.append((rotation_from_quaternion((q.x, q.y, q.z, q.w)), np.array([p.x, p.y, p.z])))
    return np.asarray(stamps), poses


def truth_at(stamps: np.ndarray, poses: list[tuple[np.ndarray, np.ndarray]], stamp: int
             ) -> tuple[np.ndarray, np.ndarray]:
    return poses[int(np.argmin(np.abs(stamps - stamp)))]


@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("stop_and_go")
    code = main(["run", "--scenario", "long_stop_and_go", "--duration", "30", "--out", str(out), "--no-progress"])
    assert code == 1  # ran, but the goal is 120 m away: the time limit ends it
    return out, json.loads((out / "summary.json").read_text())


def test_short_stop_and_go_drive_measures_the_steps_between_stops(short_run: tuple[Path, dict[str, Any]]) -> None:
    out, summary = short_run
    assert summary["collisions"] == 0 and summary["stops"] == []  # cadence stops are not anomalies
    assert summary["messages_logged"] == summary["messages_published"]
    stamps, poses = body_truth(out)
    motions = [m for _, _, m in TelemetryFile(out / "telemetry.mcap").iter_messages(["/vo/motion"])
               if isinstance(m, VisualMotion)]
    assert motions
    large = 0
    for motion in motions:
        curr = motion.timestamp.sec * NS + motion.timestamp.nsec
        for stamp in (motion.prev_stamp_ns, curr):  # both frames taken at rest
            before, after = truth_at(stamps, poses, stamp - NS // 10), truth_at(stamps, poses, stamp + NS // 10)
            assert np.linalg.norm(after[1] - before[1]) < 0.005
        _, t = predicted_camera_motion(truth_at(stamps, poses, motion.prev_stamp_ns), truth_at(stamps, poses, curr),
                                       VisualOdometryParams())
        step = float(np.linalg.norm(t))
        assert motion.ok, motion.reason
        assert np.linalg.norm(np.asarray(motion.t) - t) < 0.02 + 0.03 * step
        large += int(step > 0.8)
    assert large >= 2  # steps of 1 m, or shorter where 15 deg of turn ended them
    assert 2.5 <= summary["distance_m"] <= 4.5

"""Tracking behaviour on synthetic sequences with exactly known boxes (small frames, deterministic)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from components.tracker import TargetTracker, TrackerParams, TrackState
from components.tracker.geometry import Pose
from components.tracker.synthetic import Sequence, approach_poses, centre_errors, cover_box, render_sequence

FRAME = (200, 150)
TARGET = (200.0, 200.0)
BOX = (32.0, 32.0)  # photo pixels: 24 px in the first frame, 48 px after the 2x zoom


def approach(texture: np.ndarray, seed: int = 0, n_frames: int = 40) -> Sequence:
    """Pan, roll to +-15 deg and 2x zoom over ``n_frames`` 200 x 150 frames, noise sigma 4."""
    rng = np.random.default_rng(seed)
    poses = approach_poses(n_frames, FRAME, rng, pan_px=(30.0, 18.0), shake_px=0.5)
    return render_sequence(texture, TARGET, BOX, poses, FRAME, 4.0, rng)


def run(tracker: TargetTracker, frames: np.ndarray, first_box: np.ndarray) -> tuple[np.ndarray, np.ndarray, list]:
    tracker.init(frames[0], tuple(first_box))
    boxes, oks, states = [tuple(first_box)], [True], [TrackState.TRACKING]
    for frame in frames[1:]:
        ok, box = tracker.update(frame)
        boxes.append(box)
        oks.append(ok)
        states.append(tracker.state)
    return np.array(boxes), np.array(oks), states


@pytest.mark.parametrize("colour", [False, True], ids=["gray", "bgr"])
def test_follows_pan_roll_and_2x_zoom(texture: np.ndarray, colour: bool) -> None:
    sequence = approach(texture)
    frames = np.stack([cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) for f in sequence.frames]) if colour else sequence.frames
    tracker = TargetTracker()
    boxes, oks, _ = run(tracker, frames, sequence.boxes[0])
    errors = centre_errors(boxes, sequence.boxes)
    assert oks.all()
    assert errors.mean() < 0.5 and errors.max() < 1.5
    assert tracker.scale == pytest.approx(2.0, rel=0.03)
    assert tracker.rotation_deg == pytest.approx(-15.0, abs=1.0)  # roll at the end: 15 deg * sin(1.5 pi)
    assert boxes[-1][2] == pytest.approx(sequence.boxes[-1][2], rel=0.03)
    assert tracker.confidence > 0.8


def test_similarity_model_also_tracks(texture: np.ndarray) -> None:
    sequence = approach(texture, seed=1)
    boxes, oks, _ = run(TargetTracker(TrackerParams(motion_model="similarity")), sequence.frames, sequence.boxes[0])
    assert oks.all()
    assert centre_errors(boxes, sequence.boxes).max() < 1.5


def test_follows_slant_foreshortening(texture: np.ndarray) -> None:
    """A ground target seen ever more steeply: its image stretches vertically by 1.6x (outside a similarity)."""
    rng = np.random.default_rng(2)
    n_frames = 40
    poses = approach_poses(n_frames, FRAME, rng, pan_px=(20.0, 10.0), shake_px=0.5, zoom=1.3)
    squash = list(np.linspace(0.6, 1.0, n_frames))
    sequence = render_sequence(texture, TARGET, BOX, poses, FRAME, 4.0, rng, squash=squash)
    tracker = TargetTracker()
    boxes, oks, _ = run(tracker, sequence.frames, sequence.boxes[0])
    assert oks.all()
    assert centre_errors(boxes, sequence.boxes).max() < 1.5
    assert boxes[-1][3] == pytest.approx(sequence.boxes[-1][3], rel=0.05)


def test_exposure_change_is_absorbed(texture: np.ndarray) -> None:
    rng = np.random.default_rng(3)
    poses = approach_poses(30, FRAME, rng, pan_px=(20.0, 10.0), shake_px=0.5)
    exposure = list(1.0 + 0.3 * np.sin(np.linspace(0.0, 2.0 * np.pi, 30)))
    sequence = render_sequence(texture, TARGET, BOX, poses, FRAME, 4.0, rng, exposure=exposure)
    boxes, oks, _ = run(TargetTracker(), sequence.frames, sequence.boxes[0])
    assert oks.all()
    assert centre_errors(boxes, sequence.boxes).max() < 1.5


def test_reacquires_after_brief_occlusion(texture: np.ndarray, other_texture: np.ndarray) -> None:
    """A rock hides the target for 5 frames while the camera jerks; the target is re-detected at once."""
    rng = np.random.default_rng(4)
    hidden = range(15, 20)
    poses = approach_poses(40, FRAME, rng, pan_px=(30.0, 18.0), shake_px=0.5)
    poses = [Pose(p.cx + 30.0, p.cy - 20.0, p.scale, p.angle) if k >= hidden.start + 2 else p
             for k, p in enumerate(poses)]
    sequence = render_sequence(texture, TARGET, BOX, poses, FRAME, 4.0, rng)
    rock = other_texture[:60, :60]
    frames = np.stack([cover_box(f, tuple(b), rock) if k in hidden else f
                       for k, (f, b) in enumerate(zip(sequence.frames, sequence.boxes, strict=True))])
    boxes, oks, states = run(TargetTracker(), frames, sequence.boxes[0])
    errors = centre_errors(boxes, sequence.boxes)
    assert errors[:hidden.start].max() < 1.5
    assert not oks[list(hidden)].any()
    assert all(states[k] is TrackState.OCCLUDED for k in hidden)
    assert oks[hidden.stop:].all()
    assert errors[hidden.stop:].max() < 1.5


def test_prediction_follows_the_hidden_target(texture: np.ndarray, other_texture: np.ndarray) -> None:
    """While hidden, the box keeps moving with the target's recent motion instead of freezing."""
    sequence = approach(texture, seed=4)
    hidden = range(15, 20)
    frames = np.stack([cover_box(f, tuple(b), other_texture[:60, :60]) if k in hidden else f
                       for k, (f, b) in enumerate(zip(sequence.frames, sequence.boxes, strict=True))])
    boxes, _, _ = run(TargetTracker(), frames[:hidden.stop], sequence.boxes[0])
    errors = centre_errors(boxes, sequence.boxes[:hidden.stop])
    frozen = centre_errors(boxes[hidden.start - 1:hidden.start], sequence.boxes[hidden.stop - 1:hidden.stop])
    assert errors[-1] < 0.6 * frozen[0]


def test_reports_lost_when_target_leaves_the_image(texture: np.ndarray) -> None:
    rng = np.random.default_rng(5)
    poses = [Pose(100.0 + 8.0 * k, 75.0, 1.0, 0.0) for k in range(25)]  # exits past x = 200 at k = 13
    sequence = render_sequence(texture, TARGET, BOX, poses, FRAME, 4.0, rng)
    boxes, oks, states = run(TargetTracker(), sequence.frames, sequence.boxes[0])
    errors = centre_errors(boxes, sequence.boxes)
    assert oks[:10].all() and errors[:10].max() < 1.5
    assert states[-1] is TrackState.LOST and not oks[-1]
    assert not oks[14:].any()  # never claims the target once its centre is out
    assert (errors[oks] < 3.0).all()  # and never returns a wrong box with ok=True


def test_unrelated_frames_give_occluded_then_lost(texture: np.ndarray, other_texture: np.ndarray) -> None:
    sequence = approach(texture, seed=6, n_frames=12)
    params = TrackerParams(max_occluded_frames=4)
    tracker = TargetTracker(params)
    _, oks, _ = run(tracker, sequence.frames, sequence.boxes[0])
    assert oks.all()
    unrelated = render_sequence(other_texture, TARGET, BOX, [Pose(100.0, 75.0, 1.0, 0.3)] * 8, FRAME, 4.0,
                                np.random.default_rng(7)).frames
    states = []
    for frame in unrelated:
        ok, _ = tracker.update(frame)
        assert not ok
        states.append(tracker.state)
    assert states[:4] == [TrackState.OCCLUDED] * 4
    assert states[4:] == [TrackState.LOST] * 4
    assert tracker.confidence < params.reacquire_ncc


def test_lost_target_is_found_again_anywhere(texture: np.ndarray, other_texture: np.ndarray) -> None:
    """After LOST the whole frame is searched; the target reappearing elsewhere is re-acquired."""
    rng = np.random.default_rng(8)
    seen = render_sequence(texture, TARGET, BOX, [Pose(100.0, 75.0, 1.0, 0.0)] * 3, FRAME, 4.0, rng)
    blank = render_sequence(other_texture, TARGET, BOX, [Pose(100.0, 75.0, 1.0, 0.0)] * 4, FRAME, 4.0, rng)
    back = render_sequence(texture, TARGET, BOX, [Pose(60.0, 100.0, 1.05, 0.05)] * 2, FRAME, 4.0, rng)
    tracker = TargetTracker(TrackerParams(max_occluded_frames=2))
    run(tracker, seen.frames, seen.boxes[0])
    for frame in blank.frames:
        tracker.update(frame)
    assert tracker.state is TrackState.LOST
    ok, box = tracker.update(back.frames[0])
    assert ok and tracker.state is TrackState.TRACKING
    assert centre_errors(np.array([box]), back.boxes[:1])[0] < 1.0


def test_motion_prior_carries_large_jumps(texture: np.ndarray) -> None:
    """Jerky 30 px hops with zoom steps: the caller's prior from rover motion keeps the lock."""
    rng = np.random.default_rng(9)
    poses = [Pose(100.0 + (30.0 if k % 2 else -30.0), 75.0 + (k % 3 - 1) * 20.0, 0.8 * 1.06**k, 0.0)
             for k in range(16)]
    sequence = render_sequence(texture, TARGET, BOX, poses, FRAME, 4.0, rng)
    tracker = TargetTracker()
    tracker.init(sequence.frames[0], tuple(sequence.boxes[0]))
    for k in range(1, len(poses)):
        shift = (poses[k].cx - poses[k - 1].cx, poses[k].cy - poses[k - 1].cy)
        ok, box = tracker.update(sequence.frames[k], predicted_shift=shift, predicted_scale=1.06)
        assert ok
        assert centre_errors(np.array([box]), sequence.boxes[k:k + 1])[0] < 1.0


def test_state_before_init_and_after_reinit(texture: np.ndarray) -> None:
    tracker = TargetTracker()
    assert tracker.state is TrackState.LOST and tracker.confidence == 0.0
    sequence = approach(texture, seed=10, n_frames=5)
    run(tracker, sequence.frames, sequence.boxes[0])
    tracker.init(sequence.frames[0], tuple(sequence.boxes[0]))
    assert tracker.state is TrackState.TRACKING and tracker.scale == pytest.approx(1.0)
    assert tracker.frames_since_seen == 0

"""Visual odometry benchmark on exact synthetic scenes (textured planes rendered by plane homographies).

Prints, at 256x256:
- accuracy of ``stereo_vo`` and ``mono_ground_vo`` over random frame-to-frame motions (translation error
  as % of the motion, rotation error, mean NEES: 6 for a consistent covariance), against a baseline
  measured in the same run: plain least-squares PnP (SQPnP + ``cv2.solvePnPRefineLM``) on all tracked
  points (no RANSAC, no depth weighting); for the monocular fallback, the same fit without rejection;
- run time per call (median over repeats), against the bare cost of one corner detection plus one
  LK track of the same image pair;
- drift of a chained 40-step drive (``accumulate`` + ``trajectory_drift``).

Run: ``.venv/bin/python bench/bench_visual_odometry.py``
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import skimage.data
from numpy.typing import NDArray

from components.visual_odometry import (
    Pose,
    VOParams,
    VOResult,
    accumulate,
    compose,
    mono_ground_vo,
    so3_log,
    stereo_vo,
    trajectory_drift,
)
from components.visual_odometry.camera import Intrinsics, triangulate
from components.visual_odometry.features import detect_features, stereo_match, track_points
from components.visual_odometry.synthetic import (
    PinholeCamera,
    TexturedPlane,
    box_planes,
    camera_pose,
    ground_plane,
    random_texture,
    relative_motion,
    render_stereo,
    render_view,
    stereo_frames,
    wall_plane,
)
from fsw.provenance import banner

CAMERA = PinholeCamera(200.0, 200.0, 127.5, 127.5, 256, 256)
INTRINSICS = Intrinsics(CAMERA.fx, CAMERA.fy, CAMERA.cx, CAMERA.cy)
BASELINE = 0.15
HEIGHT = 1.0
PITCH = np.radians(25.0)
N_MOTIONS = 20
TIMING_REPEATS = 15


def stereo_scene() -> list[TexturedPlane]:
    """Gravel ground, a brick wall 7 m ahead, one box."""
    planes = [
        ground_plane(np.tile(skimage.data.gravel(), (4, 4)), metres_per_texel=0.012, centre=(0.0, 0.0, 4.0)),
        wall_plane(skimage.data.brick(), metres_per_texel=0.01, distance=7.0),
    ]
    return planes + box_planes(skimage.data.camera(), centre_xz=(0.6, 3.0), size=0.4, height=0.3)


def rocky_scene(rng: np.random.Generator) -> list[TexturedPlane]:
    """Gravel ground with eight textured rocks up to 0.5 m tall."""
    planes = [ground_plane(np.tile(skimage.data.gravel(), (4, 4)), metres_per_texel=0.012, centre=(0.0, 0.0, 4.0))]
    for _ in range(8):
        x, z = rng.uniform(-1.5, 1.5), rng.uniform(2.0, 5.0)
        size, height = rng.uniform(0.3, 0.6), rng.uniform(0.2, 0.5)
        planes += box_planes(random_texture(rng, 128), centre_xz=(x, z), size=size, height=height)
    return planes


def random_motion(rng: np.random.Generator) -> tuple[Pose, Pose]:
    """A start pose near the origin and a rover-like step: 5-20 cm, +-4 deg yaw, +-1 deg tilt changes."""
    x0, z0, yaw0 = rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-0.1, 0.1)
    prev = camera_pose((x0, -HEIGHT, z0), yaw=yaw0, pitch_down=PITCH)
    step = rng.uniform(0.05, 0.2)
    curr = camera_pose(
        (x0 + step * np.sin(yaw0), -HEIGHT, z0 + step * np.cos(yaw0)),
        yaw=yaw0 + np.radians(rng.uniform(-4.0, 4.0)),
        pitch_down=PITCH + np.radians(rng.uniform(-1.0, 1.0)),
        roll=np.radians(rng.uniform(-1.0, 1.0)),
    )
    return prev, curr


@dataclass
class Accuracy:
    """Errors collected over many motions."""

    translation_pct: list[float]
    rotation_deg: list[float]
    nees: list[float]
    failures: list[str]

    def add(self, result: VOResult | Pose, truth: Pose, cov: NDArray[np.float64] | None) -> None:
        dt = truth.t - result.t
        dr = so3_log(result.R.T @ truth.R)
        self.translation_pct.append(100.0 * float(np.linalg.norm(dt) / np.linalg.norm(truth.t)))
        self.rotation_deg.append(float(np.degrees(np.linalg.norm(dr))))
        if cov is not None:
            error = np.concatenate([dt, dr])
            self.nees.append(float(error @ np.linalg.solve(cov, error)))

    def line(self, name: str) -> str:
        t, r = np.array(self.translation_pct), np.array(self.rotation_deg)
        nees = f"  mean NEES {np.mean(self.nees):5.1f}" if self.nees else ""
        return (
            f"{name:34s} t err median {np.median(t):5.2f}%  max {t.max():5.2f}%   "
            f"rot err median {np.median(r):.3f} deg  max {r.max():.3f} deg{nees}  failed {len(self.failures)}"
        )


def run_stereo(frames: tuple[NDArray[np.uint8], ...], params: VOParams | None = None) -> VOResult:
    """stereo_vo on (prev_left, prev_right, curr_left, curr_right) with the bench camera."""
    return stereo_vo(*frames, fx=CAMERA.fx, fy=CAMERA.fy, cx=CAMERA.cx, cy=CAMERA.cy, baseline=BASELINE, params=params)


def plain_pnp(frames: tuple[NDArray[np.uint8], ...], params: VOParams) -> Pose:
    """Baseline: the same tracks, all of them: SQPnP start refined by ``cv2.solvePnPRefineLM`` (least-squares
    reprojection error, no outlier rejection, 3-D points taken as exact)."""
    prev_left, prev_right, curr_left, _ = frames
    corners = detect_features(prev_left, params)
    disparity, matched = stereo_match(prev_left, prev_right, corners, params)
    tracked, ok = track_points(prev_left, curr_left, corners[matched], params)
    points = triangulate(corners[matched][ok], disparity[matched][ok], INTRINSICS, BASELINE)
    pixels = tracked[ok].astype(np.float64)
    _, rvec, tvec = cv2.solvePnP(points, pixels, INTRINSICS.matrix(), None, flags=cv2.SOLVEPNP_SQPNP)
    rvec, tvec = cv2.solvePnPRefineLM(points, pixels, INTRINSICS.matrix(), None, rvec, tvec)
    R_curr_from_prev = np.asarray(cv2.Rodrigues(rvec)[0], dtype=np.float64)
    t_curr_from_prev = np.asarray(tvec, dtype=np.float64).reshape(3)
    return Pose(R_curr_from_prev.T, -(R_curr_from_prev.T @ t_curr_from_prev))


def median_ms(functions: dict[str, Callable[[], object]]) -> dict[str, float]:
    """Median wall time per call of each function, measured round-robin so load changes hit all alike."""
    times: dict[str, list[float]] = {name: [] for name in functions}
    for _ in range(TIMING_REPEATS):
        for name, function in functions.items():
            start = time.perf_counter()
            function()
            times[name].append(time.perf_counter() - start)
    return {name: 1e3 * float(np.median(samples)) for name, samples in times.items()}


def moving_boxes(rng: np.random.Generator, shift_x: float) -> list[TexturedPlane]:
    """Two large boxes near the camera (another vehicle, a lander leg...), shifted sideways by ``shift_x``."""
    texture = random_texture(rng, 128)
    return box_planes(texture, centre_xz=(-0.6 + shift_x, 2.2), size=0.7, height=0.6) + box_planes(
        texture, centre_xz=(0.7 + shift_x, 2.6), size=0.6, height=0.5
    )


def stereo_accuracy(
    scene: list[TexturedPlane], rng: np.random.Generator, *, moving_object_shift: float = 0.0
) -> tuple[Accuracy, Accuracy, tuple[NDArray[np.uint8], ...]]:
    """stereo_vo and the plain-PnP baseline over random motions; optionally with boxes that move."""
    ours, baseline = Accuracy([], [], [], []), Accuracy([], [], [], [])
    params = VOParams()
    frames: tuple[NDArray[np.uint8], ...] = ()
    seed = int(rng.integers(1 << 30))
    for _ in range(N_MOTIONS):
        prev, curr = random_motion(rng)
        if moving_object_shift:
            before = scene + moving_boxes(np.random.default_rng(seed), 0.0)
            after = scene + moving_boxes(np.random.default_rng(seed), moving_object_shift)
            frames = render_stereo(before, CAMERA, prev, BASELINE) + render_stereo(after, CAMERA, curr, BASELINE)
        else:
            frames = stereo_frames(scene, CAMERA, prev, curr, BASELINE)
        truth = relative_motion(prev, curr)
        result = run_stereo(frames)
        if result.ok:
            ours.add(result, truth, result.cov)
        else:
            ours.failures.append(result.reason)
        baseline.add(plain_pnp(frames, params), truth, None)
    return ours, baseline, frames


def ratio_line(ours: Accuracy, baseline: Accuracy) -> str:
    """How many times larger the baseline's median errors are."""
    t = np.median(baseline.translation_pct) / np.median(ours.translation_pct)
    r = np.median(baseline.rotation_deg) / np.median(ours.rotation_deg)
    return f"  error ratio baseline/ours: translation {t:.1f}x, rotation {r:.1f}x"


def mono_accuracy(scene: list[TexturedPlane], rng: np.random.Generator) -> tuple[Accuracy, Accuracy, tuple]:
    ours, no_rejection = Accuracy([], [], [], []), Accuracy([], [], [], [])
    accept_all = VOParams(ransac_threshold_px=1e3, huber_px=1e3, max_rms_px=1e3, inlier_gate_median_factor=1e6)
    arguments: tuple = ()
    for _ in range(N_MOTIONS):
        prev, curr = random_motion(rng)
        images = (render_view(scene, CAMERA, prev), render_view(scene, CAMERA, curr))
        keywords: dict[str, Any] = {
            "fx": CAMERA.fx,
            "fy": CAMERA.fy,
            "cx": CAMERA.cx,
            "cy": CAMERA.cy,
            "camera_height": HEIGHT,
            "R_level_from_cam_prev": prev.R,
            "R_level_from_cam_curr": curr.R,
        }
        truth = relative_motion(prev, curr)
        result = mono_ground_vo(*images, **keywords)
        if result.ok:
            ours.add(result, truth, result.cov)
        else:
            ours.failures.append(result.reason)
        naive = mono_ground_vo(*images, **keywords, params=accept_all)
        if naive.ok:
            no_rejection.add(naive, truth, None)
        arguments = (images, keywords)
    return ours, no_rejection, arguments


def drive_drift(scene: list[TexturedPlane], steps: int = 40) -> tuple[float, float, int]:
    """Chain stereo VO over a curving drive; returns (drift %, distance m, failed updates)."""
    world_from_cam = [camera_pose((0.0, -HEIGHT, -2.0), pitch_down=PITCH)]
    for k in range(steps):
        last = world_from_cam[-1]
        yaw = np.radians(1.0 if k < steps // 2 else -1.5)
        step = Pose(camera_pose((0.0, 0.0, 0.0), yaw=yaw).R, np.zeros(3))
        heading = compose(Pose(last.R, last.t), step)
        forward = heading.R @ np.array([0.0, 0.0, 0.1])
        forward[1] = 0.0
        world_from_cam.append(Pose(heading.R, last.t + forward))
    trajectory: list[Pose] = []
    failed = 0
    images = [stereo_frames(scene, CAMERA, pose, pose, BASELINE)[:2] for pose in world_from_cam]
    for k in range(steps):
        result = stereo_vo(
            *images[k], *images[k + 1], fx=CAMERA.fx, fy=CAMERA.fy, cx=CAMERA.cx, cy=CAMERA.cy, baseline=BASELINE
        )
        if not result.ok:
            failed += 1
            truth = relative_motion(world_from_cam[k], world_from_cam[k + 1])
            result = VOResult(ok=True, R=truth.R, t=truth.t)
        trajectory = accumulate(trajectory, result)
    start = world_from_cam[0]
    estimated = np.array(
        [[start.t[0], start.t[2]]] + [[(start.R @ p.t + start.t)[0], (start.R @ p.t + start.t)[2]] for p in trajectory]
    )
    truth_xy = np.array([[p.t[0], p.t[2]] for p in world_from_cam])
    distance = float(np.sum(np.linalg.norm(np.diff(truth_xy, axis=0), axis=1)))
    return trajectory_drift(estimated, truth_xy), distance, failed


def main() -> None:
    rng = np.random.default_rng(2026)
    print(
        f"visual odometry bench, {CAMERA.width}x{CAMERA.height}, fx={CAMERA.fx}, baseline {BASELINE} m, "
        f"camera {HEIGHT} m up, pitched {np.degrees(PITCH):.0f} deg down; {N_MOTIONS} random motions each"
    )
    print(f"OpenCV threads: {cv2.getNumThreads()}")

    scene = stereo_scene()
    ours, baseline, frames = stereo_accuracy(scene, rng)
    print("\nstereo scene (gravel ground + wall + box)")
    print(ours.line("stereo_vo"))
    print(baseline.line("baseline: LM PnP on all tracks"))
    print(ratio_line(ours, baseline))

    moving, moving_baseline, _ = stereo_accuracy(scene, rng, moving_object_shift=0.25)
    print("\nsame scene plus two large boxes that move 25 cm sideways between frames (outliers)")
    print(moving.line("stereo_vo"))
    print(moving_baseline.line("baseline: LM PnP on all tracks"))
    print(ratio_line(moving, moving_baseline))

    rocks = rocky_scene(rng)
    mono, naive, (images, keywords) = mono_accuracy(rocks, rng)
    print("\nrocky scene (gravel ground + 8 rocks up to 0.5 m), monocular ground-plane fallback")
    print(mono.line("mono_ground_vo"))
    print(naive.line("baseline: same fit, no rejection"))
    print(ratio_line(mono, naive))

    params = VOParams()
    prev_left, _, curr_left, _ = frames
    window = (params.lk_window_px, params.lk_window_px)

    def corners_and_one_track() -> None:
        corners = detect_features(prev_left, params).reshape(-1, 1, 2)
        cv2.calcOpticalFlowPyrLK(prev_left, curr_left, corners, None, winSize=window, maxLevel=params.lk_pyramid_levels)

    no_check = VOParams(check_3d3d=False)
    ms = median_ms(
        {
            "baseline: corners + one LK track": corners_and_one_track,
            "stereo_vo": lambda: run_stereo(frames),
            "stereo_vo without the 3D-3D check": lambda: run_stereo(frames, no_check),
            "mono_ground_vo": lambda: mono_ground_vo(*images, **keywords),
        }
    )
    bare = ms["baseline: corners + one LK track"]
    print(f"\nrun time per call (median of {TIMING_REPEATS}, interleaved), {CAMERA.width}x{CAMERA.height}")
    for name, value in ms.items():
        print(f"  {name:36s} {value:6.2f} ms  ({value / bare:.1f}x baseline)")

    drift, distance, failed = drive_drift(scene)
    print(f"\nchained stereo VO drive: {distance:.1f} m, drift {drift:.2f}% of distance, {failed} failed updates")


if __name__ == "__main__":
    print(banner("bench_visual_odometry"))
    main()

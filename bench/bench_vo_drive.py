"""Visual-odometry drives of ~50 m over hil_sim terrain: convergence share and trajectory drift.

The rover (hil_sim.rover, with its slip model) drives the default scenario's route over a terrain of the
default scenario's style (rocks, sand, relief; one terrain seed per drive) steered from its true pose
(rocks too tall to climb are taken off the route's corridor, as the bench does not avoid obstacles);
NavCam pairs (hil_sim.render, 256x256, sensor noise) are rendered from the true pose at
``--frame-rate`` Hz (about one pair every 0.25 m at 0.25 m/s). The `VisualOdometry` component runs
through the test harness on every pair, fed the calibrations and the true attitude (what /nav/state
gives it), in three set-ups: stereo, OF-only with the wheel-contact ground plane (default) and OF-only
with the gravity-levelled plane.

Trajectories, all sampled at the frames:
- VO: position from chaining the VO body translations, rotated by the heading integrated from VO
  alone (no gyro), with roll and pitch from truth (as an IMU gives them); an update that failed is
  bridged by the wheel odometry of that interval (as on MER) and counted;
- baseline, same run: wheel odometry (encoder speed and the wheels' yaw rate, so slip goes unseen),
  with the same true roll and pitch.
Drift = final position error / distance travelled (%). Targets: >= 97 % converged, <= 2 % drift.
Per step: horizontal translation error (% of the step) and rotation error against the true camera
motion, and the NEES of the reported 6x6 covariance against that error (mean; the attitude given is
true, so about 4 of its 6 dimensions carry error: a consistent covariance gives about 4).

Fused traverse (the stereo-failure case end to end): a `RoverEKF` fed a simulated IMU (hil_sim.sensors
ImuModel at 50 Hz), the wheel odometry, gravity updates at rest and the VO motions, with the VO fed the
filter's own attitude (closed loop, as on the rover) and wheel noise set for hil_sim's rover
(``HIL_SIM_WHEEL_NOISE``); final position error % of distance, beside the same filter without VO
(baseline, same run), and the OF-only case once more without the filter's re-opening of the odometry
scale after repeated VO rejections. Target: <= 2 % with OF-only VO.

Run: ``.venv/bin/python bench/bench_vo_drive.py`` (``--seeds 5 11 23``, ``--frame-rate 1.0``,
``--relief-scale 1.0``: monocular VO fits the local ground slope, but its drift still grows with the
relief; ``--no-fused`` skips the fused traverses).

In the running stack (``--runs DIR [DIR ...]``: folders written by ``fsw run``, e.g. of the scenario
long_stop_and_go with ``--set guidance.step_length_m=0.5`` or its 1 m default): every /vo/motion of the
recording against the true left-camera motion between its two frames (from /truth/pose), by true step
(at rest, SIL's < 0.35 m, 0.5 m, 1 m, 2 m bands). Converged = ok and translation error below 2 cm + 3 %
of the step. Baseline, same recordings: the motion the localiser's /nav/pose gives between the same
frames (what the VO component's prior is made from); ratio = VO error / that error (median).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import math
import statistics
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from components.localisation import InitialState, RoverEKF, RoverEKFParams
from components.localisation.rotations import quat_from_matrix, quat_to_matrix
from components.visual_odometry import so3_log, trajectory_drift
from components.visual_odometry.component import (
    MODE_OF_ONLY,
    VisualOdometry,
    VisualOdometryParams,
    body_from_camera,
    camera_position_body,
)
from fsw.msgs.foxglove import Time
from fsw.msgs.mission import ModeChange
from fsw.msgs.nav import NavState, VisualMotion
from fsw.msgs.vehicle import LocomotionCommand
from fsw.provenance import banner
from fsw.testing import ComponentHarness
from hil_sim.camera import StereoRig, navcam_rig, rotation_world_from_body
from hil_sim.render import sun_direction, warmup
from hil_sim.rover import DriveLimits, Rover
from hil_sim.scenario import Scenario, load
from hil_sim.sensors import ImuModel, StereoCamera
from hil_sim.terrain import Terrain

Array = np.ndarray

SPEED_M_S = 0.25
SIM_DT_S = 0.02
WAYPOINT_REACHED_M = 0.6
TIME_LIMIT_S = 600.0
BLOCKED_LIMIT_S = 3.0
ROUTE_CORRIDOR_M = 3.0
FRAME_PERIOD_NS = 1_000_000_000
GRAVITY_UPDATE_EVERY = 5
"""Sim steps (50 Hz) between gravity-direction updates of the fused filter (it applies them only at rest)."""
HIL_SIM_WHEEL_NOISE = (0.02, 0.1, 0.1)
"""Wheel-odometry noise of the fused filter for hil_sim's rover (slip noise, side-slip on slopes, suspension):
forward speed, lateral and vertical velocity sigmas, m/s.
With RoverEKFParams' defaults (0.005, 0.01, 0.01 m/s) the wheel constraints pull the filter's attitude by
mrad per second and it rejects even exact VO as an outlier (NIS) about half the time on these drives."""


def quaternion_xyzw(R: Array) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method)."""
    trace = float(np.trace(R))
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        return ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s)
    i = int(np.argmax(np.diag(R)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * math.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (R[j, i] + R[i, j]) / s
    q[k] = (R[k, i] + R[i, k]) / s
    q[3] = (R[k, j] - R[j, k]) / s
    return q[0], q[1], q[2], q[3]


def yaw_of(R: Array) -> float:
    """Heading of a body-to-world rotation Rz(yaw) Ry(pitch) Rx(roll)."""
    return math.atan2(R[1, 0], R[0, 0])


@dataclass
class Sample:
    """One NavCam frame and the truth and wheel odometry at it."""

    index: int
    left: Array
    right: Array
    R_world_from_body: Array
    position: Array
    pitch: float
    roll: float
    wheel_distance_m: float
    wheel_yaw_rad: float
    wheel_xy: Array
    t: float = 0.0
    imu: Array = field(default_factory=lambda: np.zeros((0, 7)))
    """IMU samples since the previous frame: rows (t, gyro xyz, accel xyz)."""
    wheels: Array = field(default_factory=lambda: np.zeros((0, 3)))
    """Wheel odometry since the previous frame: rows (t, forward speed, yaw rate)."""


def steer(rover: Rover, target: tuple[float, float]) -> LocomotionCommand:
    """Carrot chasing on the true pose: the arc through the target."""
    st = rover.state
    dx, dy = target[0] - st.x, target[1] - st.y
    distance = max(math.hypot(dx, dy), 1e-6)
    alpha = math.atan2(dy, dx) - st.yaw
    alpha = math.atan2(math.sin(alpha), math.cos(alpha))
    curvature = max(-1.0, min(1.0, 2.0 * math.sin(alpha) / max(distance, 1.5)))
    return LocomotionCommand(mode="drive", speed_m_s=SPEED_M_S, curvature_1_m=curvature)


def drive(terrain: Terrain, scenario: Scenario, camera: StereoCamera, frame_rate_hz: float,
          rng: np.random.Generator, imu_rng: np.random.Generator) -> Iterator[Sample]:
    """Drive the scenario's route; yield a rendered pair every 1 / frame_rate_hz seconds, with the IMU
    (from ``imu_rng``, so the drive itself does not depend on it) and wheel odometry since the last."""
    start = scenario.file.start
    rover = Rover(terrain, x=start.x, y=start.y, yaw=math.radians(start.yaw_deg), rng=rng)
    route = scenario.route()
    frame_every = max(1, round(1.0 / (frame_rate_hz * SIM_DT_S)))
    wheel_yaw, wheel_distance = rover.state.yaw, 0.0
    wheel_xy = np.array([rover.state.x, rover.state.y])
    imu_model = ImuModel(rng=imu_rng)
    imu: list[list[float]] = []
    wheels: list[list[float]] = []
    blocked_s, t, step, index = 0.0, 0.0, 0, 0
    while route and t < TIME_LIMIT_S and blocked_s < BLOCKED_LIMIT_S:
        if step % frame_every == 0:
            frame = camera.capture(terrain, rover.rotation(), rover.position())
            st = rover.state
            yield Sample(index, frame.left, frame.right, rover.rotation(), rover.position(), st.pitch, st.roll,
                         wheel_distance, wheel_yaw, wheel_xy.copy(), t, np.array(imu).reshape(-1, 7),
                         np.array(wheels).reshape(-1, 3))
            imu, wheels = [], []
            index += 1
        if math.hypot(route[0][0] - rover.state.x, route[0][1] - rover.state.y) < WAYPOINT_REACHED_M:
            route.pop(0)
            continue
        rover.command(steer(rover, route[0]), t)
        rover.step(SIM_DT_S)
        st = rover.state
        blocked_s = blocked_s + SIM_DT_S if st.blocked else 0.0
        wheel_yaw += st.wheel_yaw_rate_rad_s * SIM_DT_S
        wheel_distance += st.wheel_speed_m_s * SIM_DT_S
        R_wheel = rotation_world_from_body(wheel_yaw, st.pitch, st.roll)
        wheel_xy += (R_wheel @ np.array([st.wheel_speed_m_s * SIM_DT_S, 0.0, 0.0]))[:2]
        t += SIM_DT_S
        step += 1
        sample = imu_model.sample(st.omega_body, rover.specific_force_body(), SIM_DT_S)
        imu.append([t, *sample.gyro, *sample.accel])
        wheels.append([t, st.wheel_speed_m_s, st.wheel_yaw_rate_rad_s])
    if blocked_s >= BLOCKED_LIMIT_S:
        print(f"  (drive ended early: blocked by a rock at ({rover.state.x:.1f}, {rover.state.y:.1f}))")


def clear_tall_rocks_along(terrain: Terrain, route: list[tuple[float, float]]) -> int:
    """Take the rocks the rover cannot climb off the route's corridor (the bench steers blindly)."""
    rocks = terrain.rock_array()
    tall = rocks[rocks[:, 3] > DriveLimits().climb_height_m]
    removed = 0
    for (x0, y0), (x1, y1) in itertools.pairwise(route):
        a, d = np.array([x0, y0]), np.array([x1 - x0, y1 - y0])
        along = np.clip((tall[:, :2] - a) @ d / max(float(d @ d), 1e-12), 0.0, 1.0)
        gap = np.linalg.norm(tall[:, :2] - (a + along[:, None] * d), axis=1) - 0.5 * tall[:, 2]
        for x, y in tall[gap < ROUTE_CORRIDOR_M, :2]:
            removed += terrain.clear_area(float(x), float(y), 0.0)
    return removed


@dataclass
class VOChain:
    """Trajectory from VO translations and VO heading, true roll/pitch; failures bridged by wheels."""

    params: VisualOdometryParams
    side: str = "left"
    yaw: float = 0.0
    position: Array = field(default_factory=lambda: np.zeros(3))
    xy: list[Array] = field(default_factory=list)
    attempts: int = 0
    failures: int = 0
    step_translation_pct: list[float] = field(default_factory=list)
    step_rotation_deg: list[float] = field(default_factory=list)
    step_nees: list[float] = field(default_factory=list)
    reasons: dict[str, int] = field(default_factory=dict)

    def start(self, sample: Sample) -> None:
        self.yaw = yaw_of(sample.R_world_from_body)
        self.position = sample.position.copy()
        self.xy = [self.position[:2].copy()]

    def advance(self, prev: Sample, curr: Sample, motion: VisualMotion | None, rig: StereoRig) -> None:
        R_world_prev = rotation_world_from_body(self.yaw, prev.pitch, prev.roll)
        if motion is not None and motion.ok:
            R_cam = np.asarray(motion.R).reshape(3, 3)
            t_cam = np.asarray(motion.t)
            side = "right" if motion.camera.endswith("right") else "left"
            R_bc = body_from_camera(math.radians(self.params.pitch_down_deg))
            p_bc = camera_position_body(self.params, side)
            R_body = R_bc @ R_cam @ R_bc.T
            t_body = R_bc @ t_cam - (R_body - np.eye(3)) @ p_bc
            self.yaw = yaw_of(R_world_prev @ R_body)
            self.position = self.position + R_world_prev @ t_body
            self._score(prev, curr, R_cam, t_cam, np.asarray(motion.cov).reshape(6, 6), rig, side)
        else:
            self.failures += 1
            reason = motion.reason.split(":")[0] if motion is not None else "no update"
            self.reasons[reason] = self.reasons.get(reason, 0) + 1
            self.yaw += curr.wheel_yaw_rad - prev.wheel_yaw_rad
            step = np.array([curr.wheel_distance_m - prev.wheel_distance_m, 0.0, 0.0])
            self.position = self.position + R_world_prev @ step
        self.attempts += 1
        self.xy.append(self.position[:2].copy())

    def _score(self, prev: Sample, curr: Sample, R_cam: Array, t_cam: Array, cov: Array, rig: StereoRig,
               side: str) -> None:
        poses = []
        for sample in (prev, curr):
            pose = rig.left_pose(sample.R_world_from_body, sample.position)
            poses.append(pose.offset_along_x(rig.baseline_m) if side == "right" else pose)
        R_true = poses[0].R_world_from_cam.T @ poses[1].R_world_from_cam
        horizontal_true = (poses[1].position - poses[0].position)[:2]
        horizontal = (poses[0].R_world_from_cam @ t_cam)[:2]
        length = float(np.linalg.norm(horizontal_true))
        if length > 0.05:
            self.step_translation_pct.append(100.0 * float(np.linalg.norm(horizontal - horizontal_true)) / length)
        self.step_rotation_deg.append(math.degrees(float(np.linalg.norm(so3_log(R_cam.T @ R_true)))))
        t_true = poses[0].R_world_from_cam.T @ (poses[1].position - poses[0].position)
        error = np.concatenate([t_true - t_cam, so3_log(R_cam.T @ R_true)])
        self.step_nees.append(float(error @ np.linalg.solve(cov, error)))


@dataclass
class Setup:
    """One VO configuration under test: its harnessed component and its trajectory."""

    label: str
    harness: ComponentHarness
    chain: VOChain
    step_s: list[float] = field(default_factory=list)

    @classmethod
    def make(cls, label: str, camera: StereoCamera, of_only: bool, **params: object) -> Setup:
        h = ComponentHarness(VisualOdometry, params=dict(params), rate_hz=1.0)
        for side in ("left", "right"):
            h.send(f"{side}_calibration", camera.calibration(side, 0))
        if of_only:
            h.send("fsw_mode", ModeChange(mode="traverse", navigation=MODE_OF_ONLY))
        assert isinstance(h.params, VisualOdometryParams)
        return cls(label, h, VOChain(h.params))

    def feed(self, sample: Sample, camera: StereoCamera, attitude: Array | None = None) -> VisualMotion | None:
        """One frame through the component; ``attitude`` (world from body) defaults to the true one."""
        h = self.harness
        stamp = h.scheduler.tick * FRAME_PERIOD_NS
        R_world_from_body = sample.R_world_from_body if attitude is None else attitude
        h.send("nav_state", NavState(
            timestamp=Time.from_ns(stamp), position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0),
            orientation=quaternion_xyzw(R_world_from_body), dim=0, covariance=[],
            position_cov_xy=(0.0, 0.0, 0.0, 0.0)), stamp_ns=stamp)
        for side, data in (("left", sample.left), ("right", sample.right)):
            h.send(side, camera.image(side, data, stamp, sample.index), stamp_ns=stamp)
        before = len(h.outputs("motion"))
        start = time.perf_counter()
        h.step()
        self.step_s.append(time.perf_counter() - start)
        out = h.outputs("motion")
        return out[-1] if len(out) > before else None


def _triple(values: Array) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in np.asarray(values).reshape(3))
    return x, y, z


@dataclass
class FusedTraverse:
    """RoverEKF on IMU, wheels, gravity at rest and (optionally) VO whose attitude comes from the filter."""

    label: str
    ekf: RoverEKF
    setup: Setup | None
    xy: list[Array] = field(default_factory=list)
    frame_t: float | None = None
    vo_accepted: int = 0
    vo_rejected: int = 0
    steps: int = 0

    @classmethod
    def make(cls, label: str, sample: Sample, setup: Setup | None, *, vo_rule: bool = True) -> FusedTraverse:
        """A filter started at the true pose; ``vo_rule=False`` turns off the re-opening of the odometry
        scale after repeated VO rejections (for comparison)."""
        vo = setup.chain.params if setup is not None else VisualOdometryParams()
        R_bc = body_from_camera(math.radians(vo.pitch_down_deg))
        speed_noise, lateral_noise, vertical_noise = HIL_SIM_WHEEL_NOISE
        params = RoverEKFParams(
            gyro_noise_density=ImuModel().noise.gyro_noise_rad_s * math.sqrt(SIM_DT_S),
            accel_noise_density=ImuModel().noise.accel_noise_m_s2 * math.sqrt(SIM_DT_S),
            camera_to_body_rotation=tuple(tuple(float(v) for v in row) for row in R_bc),
            camera_position_body=_triple(camera_position_body(vo, "left")),
            vo_timeout_s=None,
            wheel_speed_noise=speed_noise,
            lateral_velocity_noise=lateral_noise,
            vertical_velocity_noise=vertical_noise,
            scale_reset_after_vo_rejections=RoverEKFParams().scale_reset_after_vo_rejections if vo_rule else 10**9,
        )
        q = quat_from_matrix(sample.R_world_from_body)
        initial = InitialState(t=sample.t, position=_triple(sample.position),
                               quaternion=(float(q[0]), float(q[1]), float(q[2]), float(q[3])))
        return cls(label, RoverEKF(params, initial), setup)

    def advance(self, sample: Sample, camera: StereoCamera) -> None:
        """Filter the IMU and wheels up to this frame, then the VO of the frame (fed the filter's attitude)."""
        ekf = self.ekf
        for (t, *imu), (_, speed, yaw_rate) in zip(sample.imu, sample.wheels, strict=True):
            ekf.predict_imu(float(t), imu[:3], imu[3:])
            ekf.update_wheel_odometry(float(t), float(speed), float(yaw_rate))
            self.steps += 1
            if self.steps % GRAVITY_UPDATE_EVERY == 0:
                ekf.update_attitude_from_accel(float(t))
        repeated = self.frame_t is not None and sample.t <= self.frame_t  # the drive re-yields at waypoints
        if self.setup is not None and not repeated:
            motion = self.setup.feed(sample, camera, attitude=quat_to_matrix(ekf.state().quaternion))
            if self.frame_t is not None and motion is not None and motion.ok:
                result = ekf.update_visual_odometry(sample.t, np.asarray(motion.R).reshape(3, 3),
                                                    np.asarray(motion.t), np.asarray(motion.cov).reshape(6, 6),
                                                    self.frame_t)
                self.vo_accepted += int(result.accepted)
                self.vo_rejected += int(not result.accepted)
            else:
                ekf.mark_camera_frame(sample.t)
            self.frame_t = sample.t
        self.xy.append(ekf.state().position[:2].copy())


def run_drive(seed: int, frame_rate_hz: float, relief_scale: float, fused: bool) -> dict[str, dict[str, float]]:
    scenario = load("default")
    base = scenario.terrain
    config = dataclasses.replace(base, seed=seed, relief_amplitude_m=relief_scale * base.relief_amplitude_m,
                                 ridge_amplitude_m=relief_scale * base.ridge_amplitude_m)
    terrain = Terrain(config)
    f = scenario.file
    if f.world.clear_radius_m > 0:
        for x, y in [(f.start.x, f.start.y), *scenario.route()]:
            terrain.clear_area(x, y, f.world.clear_radius_m)
    removed = clear_tall_rocks_along(terrain, [(f.start.x, f.start.y), *scenario.route()])
    rig = navcam_rig(256, 256)
    camera = StereoCamera(rig, sun_direction=sun_direction(f.world.sun.azimuth_deg, f.world.sun.elevation_deg),
                          rng=np.random.default_rng(seed + 1000))
    setups = [
        Setup.make("stereo", camera, of_only=False),
        Setup.make("OF-only (wheel plane)", camera, of_only=True),
        Setup.make("OF-only (gravity plane)", camera, of_only=True, ground_plane="gravity"),
    ]
    truth_xy: list[Array] = []
    wheel_xy: list[Array] = []
    traverses: list[FusedTraverse] = []
    prev: Sample | None = None
    for sample in drive(terrain, scenario, camera, frame_rate_hz, np.random.default_rng(seed),
                        np.random.default_rng(seed + 2000)):
        truth_xy.append(sample.position[:2].copy())
        wheel_xy.append(sample.wheel_xy.copy())
        for setup in setups:
            motion = setup.feed(sample, camera)
            if prev is None:
                setup.chain.start(sample)
            else:
                setup.chain.advance(prev, sample, motion, rig)
        if prev is None and fused:
            traverses = [
                FusedTraverse.make("EKF wheels + IMU", sample, None),
                FusedTraverse.make("EKF + stereo VO", sample, Setup.make("stereo", camera, of_only=False)),
                FusedTraverse.make("EKF + OF-only VO", sample, Setup.make("OF-only", camera, of_only=True)),
                FusedTraverse.make("EKF + OF-only, no VO rule", sample, Setup.make("OF-only", camera, of_only=True),
                                   vo_rule=False),
            ]
        for traverse in traverses:
            traverse.advance(sample, camera)
        prev = sample
    truth = np.array(truth_xy)
    distance = float(np.sum(np.linalg.norm(np.diff(truth, axis=0), axis=1)))
    wheel_drift = trajectory_drift(np.array(wheel_xy), truth)
    print(f"seed {seed}: {distance:.1f} m in {len(truth)} frames ({distance / max(len(truth) - 1, 1):.2f} m per "
          f"frame; {removed} unclimbable rocks taken off the route); wheel odometry drift {wheel_drift:.2f} %")
    figures = {"wheel odometry": {"drift_pct": wheel_drift, "converged_pct": math.nan}}
    for setup in setups:
        chain = setup.chain
        drift = trajectory_drift(np.array(chain.xy), truth)
        converged = 100.0 * (chain.attempts - chain.failures) / max(chain.attempts, 1)
        figures[setup.label] = {
            "drift_pct": drift,
            "converged_pct": converged,
            "step_translation_pct": statistics.median(chain.step_translation_pct or [math.nan]),
            "step_rotation_deg": statistics.median(chain.step_rotation_deg or [math.nan]),
            "step_ms": 1e3 * statistics.median(setup.step_s),
            "nees": statistics.fmean(chain.step_nees or [math.nan]),
        }
        reasons = ", ".join(f"{n}x {r}" for r, n in sorted(chain.reasons.items(), key=lambda kv: -kv[1]))
        print(f"  {setup.label:24s} converged {converged:6.2f} %  drift {drift:5.2f} %  "
              f"(ratio to wheels {drift / wheel_drift:.2f})  per step: horizontal translation err median "
              f"{figures[setup.label]['step_translation_pct']:.2f} %, rotation err median "
              f"{figures[setup.label]['step_rotation_deg']:.3f} deg, NEES mean {figures[setup.label]['nees']:.1f}, "
              f"{figures[setup.label]['step_ms']:.0f} ms/update" + (f"  failures: {reasons}" if reasons else ""))
    baseline = math.nan
    for traverse in traverses:
        error = trajectory_drift(np.array(traverse.xy), truth)
        baseline = error if traverse.setup is None else baseline
        figures[traverse.label] = {"drift_pct": error, "converged_pct": math.nan}
        vo = (f"  VO accepted {traverse.vo_accepted}, rejected {traverse.vo_rejected}, scale re-opened "
              f"{traverse.ekf.state().scale_reopenings}x" if traverse.setup is not None else "  (baseline)")
        print(f"  {traverse.label:24s} final position error {error:5.2f} % of distance "
              f"(ratio to EKF without VO {error / baseline:.2f}){vo}")
    return figures


STEP_BANDS_M = ((0.0, 0.05), (0.05, 0.35), (0.35, 0.75), (0.75, 1.5), (1.5, 3.0))


def _pose_track(path: str, topic: str) -> tuple[Array, list[tuple[Array, Array]]]:
    """Stamps and (world-from-body rotation, position) of a PoseInFrame topic in a recording."""
    from components.frames import rotation_from_quaternion
    from fsw.telemetry_file import TelemetryFile

    stamps, poses = [], []
    for _topic, _t, msg in TelemetryFile(path).iter_messages([topic]):
        p, q = msg.pose.position, msg.pose.orientation  # type: ignore[attr-defined]
        stamps.append(msg.timestamp.sec * 1_000_000_000 + msg.timestamp.nsec)  # type: ignore[attr-defined]
        poses.append((rotation_from_quaternion((q.x, q.y, q.z, q.w)), np.array([p.x, p.y, p.z])))
    return np.asarray(stamps), poses


def _nearest(track: tuple[Array, list[tuple[Array, Array]]], stamp: int) -> tuple[Array, Array]:
    stamps, poses = track
    return poses[int(np.argmin(np.abs(stamps - stamp)))]


def stack_convergence(run_dirs: list[str]) -> None:
    """VO convergence by true step in recorded runs, beside the prediction from /nav/pose."""
    from components.visual_odometry.component import predicted_camera_motion
    from fsw.telemetry_file import TelemetryFile

    rows: dict[tuple[float, float], list[tuple[bool, float, float]]] = {band: [] for band in STEP_BANDS_M}
    mounting = VisualOdometryParams()
    for run in run_dirs:
        path = f"{run}/telemetry.mcap"
        truth, nav = _pose_track(path, "/truth/pose"), _pose_track(path, "/nav/pose")
        for _topic, _t, motion in TelemetryFile(path).iter_messages(["/vo/motion"]):
            assert isinstance(motion, VisualMotion)
            curr = motion.timestamp.sec * 1_000_000_000 + motion.timestamp.nsec
            _, t_true = predicted_camera_motion(_nearest(truth, motion.prev_stamp_ns), _nearest(truth, curr), mounting)
            _, t_nav = predicted_camera_motion(_nearest(nav, motion.prev_stamp_ns), _nearest(nav, curr), mounting)
            step = float(np.linalg.norm(t_true))
            vo_error = float(np.linalg.norm(np.asarray(motion.t) - t_true)) if motion.ok else math.inf
            nav_error = float(np.linalg.norm(t_nav - t_true))
            converged = motion.ok and vo_error < 0.02 + 0.03 * step
            for band in STEP_BANDS_M:
                if band[0] <= step < band[1]:
                    rows[band].append((converged, vo_error, nav_error))
    print(f"VO in the running stack ({', '.join(run_dirs)}): converged = ok and |t - t_true| < 2 cm + 3 % of the step")
    for (low, high), items in rows.items():
        if not items:
            continue
        good = sum(1 for c, _, _ in items if c)
        vo_errors = [e for _, e, _ in items if math.isfinite(e)]
        vo_median = statistics.median(vo_errors) if vo_errors else math.nan
        nav_median = statistics.median(n for _, _, n in items)
        ratio = vo_median / nav_median if nav_median > 0 else math.nan
        share = 100 * good / len(items)
        print(f"  true step {low:4.2f}-{high:4.2f} m: {len(items):4d} updates, converged {share:6.2f} %"
              f"  VO error median {100 * vo_median:5.2f} cm  /nav/pose prediction {100 * nav_median:5.2f} cm"
              f"  ratio {ratio:5.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="+", metavar="DIR",
                        help="only measure VO in these recorded runs (fsw run output folders)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[5, 11, 23], help="terrain seeds, one drive each")
    parser.add_argument("--frame-rate", type=float, default=1.0, help="NavCam pairs per second (0.25 m/s drive)")
    parser.add_argument("--relief-scale", type=float, default=1.0,
                        help="scales the terrain relief and ridges of the default scenario (1 = as shipped)")
    parser.add_argument("--no-fused", action="store_true", help="skip the fused (EKF) traverses")
    args = parser.parse_args()
    if args.runs:
        stack_convergence(args.runs)
        return
    warmup()
    print(f"terrain: default scenario style, relief x {args.relief_scale:g}; {args.frame_rate:g} pairs/s")
    results = [run_drive(seed, args.frame_rate, args.relief_scale, not args.no_fused) for seed in args.seeds]
    print(f"\nmedian over {len(results)} drives (targets: converged >= 97 %, drift <= 2 %):")
    wheel = statistics.median(r["wheel odometry"]["drift_pct"] for r in results)
    print(f"  {'wheel odometry':24s} drift {wheel:5.2f} %  (baseline)")
    for label in [k for k in results[0] if k != "wheel odometry" and not k.startswith("EKF")]:
        drift = statistics.median(r[label]["drift_pct"] for r in results)
        converged = statistics.median(r[label]["converged_pct"] for r in results)
        worst = max(r[label]["drift_pct"] for r in results)
        nees = statistics.median(r[label]["nees"] for r in results)
        print(f"  {label:24s} converged {converged:6.2f} %  drift {drift:5.2f} % (worst {worst:.2f} %)  "
              f"drift ratio to wheel odometry {drift / wheel:.2f}  NEES mean {nees:.1f}")
    fused = [k for k in results[0] if k.startswith("EKF")]
    if fused:
        print("fused traverses, final position error % of distance (target with OF-only VO: <= 2 %):")
        ekf_baseline = statistics.median(r[fused[0]]["drift_pct"] for r in results)
        for label in fused:
            error = statistics.median(r[label]["drift_pct"] for r in results)
            worst = max(r[label]["drift_pct"] for r in results)
            print(f"  {label:24s} median {error:5.2f} % (worst {worst:.2f} %)  ratio to EKF without VO "
                  f"{error / ekf_baseline:.2f}")


if __name__ == "__main__":
    print(banner("bench_vo_drive"))
    main()

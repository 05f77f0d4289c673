"""VisualOdometry component: camera motion between NavCam frames, stereo or optical-flow-only (monocular).

Each new NavCam frame is compared with the previous one (the reference) and one `VisualMotion` is
published on `/vo/motion` per attempted update, `ok=False` with a reason when it failed. Modes:

- `stereo`: both cameras gave usable frames now and at the reference; `stereo_vo` on the left camera;
- `of_only`: monocular ground-plane VO (the seed paper's optical-flow-only fallback) on one camera,
  when FDIR (`/fdir/response`) or the mode manager (`/fsw/mode`) asks for it, or by itself when one
  camera's frames stop arriving, freeze or go blank (the camera that still works is used).

Left and right frames are paired by stamp (the image's capture `timestamp`, else its header stamp); a
frame whose partner has not come within `pair_timeout_s`, or whose partner side has already sent a
newer frame, is used alone. The reference always moves to the newest frame, also after a failed update,
as the localisation filter re-clones its pose at every camera frame.

Large steps (the seed's long range traverse: 0.5 m and 1-2 m between frames): the poses on `/nav/state`
at the two frame stamps (the localiser's estimate, carried between frames by wheel odometry and the IMU,
plus whatever correction the filter applied in between, a few cm) give the predicted camera motion.
When it predicts a step of at least `prior_min_step_m`, stereo VO gets it as `prior`: the tracks start
where it puts them and the per-frame plausibility limits scale with it (2x the predicted step, at least
MER's 0.75 m / 18 deg). Shorter steps run as without a prediction. With `rest_frames_only`, only frames
taken at rest (by `/nav/state`'s speed and turn rate) are used: VO measures stop to stop.

Monocular VO needs the camera attitude relative to the ground plane. It comes from the rover attitude on
`/nav/state` (interpolated to the frame stamps) and the NavCam mounting (params; the defaults are the
simulator's NavCam preset: rig centre 2.0 m above the ground on the body z axis, 0.15 m baseline,
25 deg down). `ground_plane = "wheels"` takes the plane of the wheel contacts at the reference frame
(body x-y plane); `"gravity"` the horizontal plane through the ground point under the rover. Only the
relative attitude of the two frames and their tilt matter, never the absolute heading.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Annotated, Literal

import msgspec
import numpy as np
from numpy.typing import NDArray

from components.frames import body_from_camera, rotation_from_quaternion, stamp_ns
from components.visual_odometry.mono import mono_ground_vo
from components.visual_odometry.result import VOParams, VOResult
from components.visual_odometry.stereo import stereo_vo
from fsw.component import Component, Input, Output, Overflow, Telemetry
from fsw.context import StepContext
from fsw.msgs.core import Severity
from fsw.msgs.fdir import FdirResponse
from fsw.msgs.foxglove import Time
from fsw.msgs.mission import ModeChange
from fsw.msgs.nav import NavState, VisualMotion
from fsw.msgs.sensors import CameraCalibration, Image
from fsw.params import Params

Array = NDArray[np.float64]

MODE_STEREO = "stereo"
MODE_OF_ONLY = "of_only"
SIDES = ("left", "right")

_NS = 1_000_000_000
_BLANK_RANGE_DN = 8
_ATTITUDE_HISTORY = 2048


class VisualOdometryParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """NavCam mounting, frame pairing, and VO tuning (`vo`: overrides of `VOParams` fields by name)."""

    rig_position_body: tuple[float, float, float] = (0.0, 0.0, 2.0)
    """Midpoint of the two cameras in the body frame (x fwd, y left, z up; origin on the ground under the
    rover centre), m: its z is the cameras' height above the ground, which scales monocular VO."""
    baseline_m: Annotated[float, msgspec.Meta(gt=0.0, le=2.0)] = 0.15
    """Used when the right calibration does not give the baseline (P[3] = -fx * baseline)."""
    pitch_down_deg: Annotated[float, msgspec.Meta(ge=-90.0, le=90.0)] = 25.0
    ground_plane: Literal["wheels", "gravity"] = "wheels"
    """Monocular VO's ground: the wheel-contact plane at the reference frame, or the horizontal plane. On
    the default scenario's relief "wheels" drifted 2-11x less over 50 m (bench/bench_vo_drive.py)."""
    pair_tolerance_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.001
    pair_timeout_s: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.25
    min_interval_s: Annotated[float, msgspec.Meta(ge=0.0, le=60.0)] = 0.0
    """Frames closer than this to the reference are skipped (keeps the cost down at high frame rates)."""
    attitude_max_age_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.25
    """How far from the nearest /nav/state sample a frame stamp may be for monocular VO."""
    success_window: Annotated[int, msgspec.Meta(ge=1, le=100_000)] = 100
    prior_min_step_m: Annotated[float, msgspec.Meta(ge=0.0, le=100.0)] = 0.3
    """Stereo VO is given the motion predicted by /nav/state (the localiser's wheel-odometry and IMU
    propagation between the two frames) when that predicts a step at least this long: it seeds the
    tracks and scales the per-frame limits (VOParams.prior_step_factor). Shorter steps, SIL's 0.15-0.2 m
    at 1 Hz, need no guess and run exactly as without it. 0: always when /nav/state covers the frames."""
    rest_frames_only: bool = False
    """Only frames taken at rest become VO frames (the long range traverse's stop, observe, proceed):
    frames while the rover moves or turns are skipped, the reference stays at the last frame at rest.
    A frame whose motion /nav/state does not give is used."""
    rest_speed_m_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.01
    rest_turn_rate_deg_s: Annotated[float, msgspec.Meta(gt=0.0, le=90.0)] = 0.5
    vo: dict[str, bool | int | float] = {}

    def __post_init__(self) -> None:
        vo_params(self)


def vo_params(params: VisualOdometryParams) -> VOParams:
    """The VO tuning: defaults with the `vo` overrides; ValueError naming a bad or unknown field."""
    known = VOParams.__dataclass_fields__
    for name in params.vo:
        if name not in known:
            raise ValueError(f"vo.{name}: unknown VO parameter (known: {', '.join(known)})")
    return VOParams(**{name: _as_field_type(name, value) for name, value in params.vo.items()})  # type: ignore[arg-type]


def _as_field_type(name: str, value: bool | int | float) -> bool | int | float:
    """A whole float given for an integer VO field (TOML writes 300.0 as easily as 300) as an int."""
    default = getattr(VOParams, name)
    if isinstance(default, int) and not isinstance(default, bool) and isinstance(value, float) and value.is_integer():
        return int(value)
    return value


# -- geometry ----------------------------------------------------------------------------------------


def camera_position_body(params: VisualOdometryParams, side: str) -> Array:
    """Optical centre of one camera in the body frame: half a baseline either side of the rig centre."""
    sign = -0.5 if side == "left" else 0.5
    x_axis = body_from_camera(math.radians(params.pitch_down_deg))[:, 0]
    return np.asarray(params.rig_position_body, dtype=np.float64) + sign * params.baseline_m * x_axis


def levelled_from_camera(R_world_from_cam: Array, down: Array) -> Array:
    """``R_level_from_cam`` for mono VO: levelled y along ``down`` (plane normal), z the camera's heading."""
    forward = R_world_from_cam[:, 2] - (R_world_from_cam[:, 2] @ down) * down
    length = float(np.linalg.norm(forward))
    if length < 1e-6:
        raise ValueError("camera looks along the ground-plane normal: no heading to level it by")
    z_axis = forward / length
    return np.stack([np.cross(down, z_axis), down, z_axis]) @ R_world_from_cam


@dataclass(frozen=True)
class MonoGeometry:
    """What mono VO needs besides the images: camera height and the two levelled attitudes."""

    height_m: float
    R_level_from_cam_prev: Array
    R_level_from_cam_curr: Array


def mono_geometry(
    R_world_from_body_prev: Array, R_world_from_body_curr: Array, params: VisualOdometryParams, side: str
) -> MonoGeometry:
    """Ground plane and camera attitudes relative to it for a camera moving between two body attitudes."""
    R_bc = body_from_camera(math.radians(params.pitch_down_deg))
    down = -R_world_from_body_prev[:, 2] if params.ground_plane == "wheels" else np.array([0.0, 0.0, -1.0])
    height = -float((R_world_from_body_prev @ camera_position_body(params, side)) @ down)
    if not height > 0.0:
        raise ValueError(f"camera {side} is not above the ground plane (height {height:.3f} m)")
    return MonoGeometry(
        height,
        levelled_from_camera(R_world_from_body_prev @ R_bc, down),
        levelled_from_camera(R_world_from_body_curr @ R_bc, down),
    )


@dataclass(frozen=True)
class NavSample:
    """One /nav/state sample: unit quaternion (x y z w), position and velocity in the world frame."""

    quaternion: Array
    position: Array
    velocity: Array


class AttitudeHistory:
    """Recent rover states from /nav/state (attitude, position, velocity), looked up at frame stamps by
    interpolation. Long enough for the stop-and-go cadence's frames, about 10 s apart (40 s at 50 Hz)."""

    def __init__(self, size: int = _ATTITUDE_HISTORY) -> None:
        self.samples: deque[tuple[int, NavSample]] = deque(maxlen=size)

    def add(self, stamp_ns: int, quaternion: tuple[float, float, float, float],
            position: tuple[float, float, float] = (0.0, 0.0, 0.0),
            velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        q = np.asarray(quaternion, dtype=np.float64)
        p, v = np.asarray(position, dtype=np.float64), np.asarray(velocity, dtype=np.float64)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or not np.linalg.norm(q) > 1e-9:
            return
        if p.shape != (3,) or v.shape != (3,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(v))):
            return
        if self.samples and stamp_ns <= self.samples[-1][0]:
            return
        self.samples.append((stamp_ns, NavSample(q / np.linalg.norm(q), p, v)))

    def _bracket(self, stamp_ns: int, max_age_ns: int) -> tuple[NavSample, NavSample, float, float] | None:
        """The samples either side of ``stamp_ns``, the weight of the later one and their spacing (s);
        None when no sample lies within ``max_age_ns``. Outside the history both are the end sample."""
        if not self.samples:
            return None
        stamps = [s for s, _ in self.samples]
        i = int(np.searchsorted(stamps, stamp_ns))
        if i == 0 or i == len(stamps):
            stamp, sample = self.samples[0 if i == 0 else -1]
            if abs(stamp_ns - stamp) > max_age_ns:
                return None
            return sample, sample, 0.0, 0.0
        (s0, a), (s1, b) = self.samples[i - 1], self.samples[i]
        if min(stamp_ns - s0, s1 - stamp_ns) > max_age_ns:
            return None
        return a, b, (stamp_ns - s0) / (s1 - s0), (s1 - s0) / _NS

    def at(self, stamp_ns: int, max_age_ns: int) -> Array | None:
        """World-from-body rotation at ``stamp_ns`` (normalised linear quaternion interpolation), or None
        when no sample lies within ``max_age_ns`` of it."""
        found = self._bracket(stamp_ns, max_age_ns)
        if found is None:
            return None
        a, b, w, _ = found
        q1 = -b.quaternion if a.quaternion @ b.quaternion < 0.0 else b.quaternion
        return rotation_from_quaternion(_quadruple((1.0 - w) * a.quaternion + w * q1))

    def pose_at(self, stamp_ns: int, max_age_ns: int) -> tuple[Array, Array] | None:
        """World-from-body rotation and body position at ``stamp_ns`` (interpolated), or None."""
        found = self._bracket(stamp_ns, max_age_ns)
        R = self.at(stamp_ns, max_age_ns)
        if found is None or R is None:
            return None
        a, b, w, _ = found
        return R, (1.0 - w) * a.position + w * b.position

    def motion_at(self, stamp_ns: int, max_age_ns: int) -> tuple[float, float] | None:
        """Speed (m/s, interpolated) and turn rate (rad/s, between the bracketing samples) at ``stamp_ns``,
        or None when the history does not cover it with two samples."""
        found = self._bracket(stamp_ns, max_age_ns)
        if found is None or found[3] <= 0.0:
            return None
        a, b, w, spacing_s = found
        speed = float(np.linalg.norm((1.0 - w) * a.velocity + w * b.velocity))
        turn = rotation_from_quaternion(_quadruple(a.quaternion)).T @ rotation_from_quaternion(_quadruple(b.quaternion))
        angle = math.acos(max(-1.0, min(1.0, 0.5 * (float(np.trace(turn)) - 1.0))))
        return speed, angle / spacing_s


def predicted_camera_motion(prev_body: tuple[Array, Array], curr_body: tuple[Array, Array],
                            params: VisualOdometryParams, side: str = "left") -> tuple[Array, Array]:
    """Camera motion ``(R, t)`` with ``X_prev = R @ X_curr + t`` from two body poses (world-from-body
    rotation, position) and the NavCam mounting: the prediction stereo VO starts from."""
    R_bc = body_from_camera(math.radians(params.pitch_down_deg))
    offset = camera_position_body(params, side)
    (R_prev, p_prev), (R_curr, p_curr) = prev_body, curr_body
    R_wc_prev, R_wc_curr = R_prev @ R_bc, R_curr @ R_bc
    c_prev, c_curr = p_prev + R_prev @ offset, p_curr + R_curr @ offset
    return R_wc_prev.T @ R_wc_curr, R_wc_prev.T @ (c_curr - c_prev)


# -- frames ------------------------------------------------------------------------------------------


def image_problem(image: Image) -> str:
    """'' if the image is a usable mono8 frame, else what is wrong with it."""
    data = image.data
    if image.encoding != "mono8":
        return f"encoding {image.encoding!r} is not mono8"
    if not isinstance(data, np.ndarray) or data.dtype != np.uint8 or data.ndim != 2:
        return f"data must be a 2-D uint8 array, got {getattr(data, 'dtype', type(data).__name__)}"
    if data.shape != (image.height, image.width):
        return f"data shape {data.shape} differs from {image.height}x{image.width}"
    if int(data.max()) - int(data.min()) < _BLANK_RANGE_DN:
        return "blank frame (no contrast)"
    return ""


@dataclass(frozen=True)
class Frame:
    """The images of one stamp: both sides, or the one that came."""

    stamp_ns: int
    images: dict[str, Image]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics from a CameraCalibration, and the stereo baseline if it gives one."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    baseline_m: float | None


def intrinsics_from(calibration: CameraCalibration) -> Intrinsics:
    """Read K (and the baseline from P[3] = -fx * baseline) from a calibration message."""
    if len(calibration.K) != 9 or len(calibration.P) != 12:
        raise ValueError(f"calibration {calibration.frame_id}: K needs 9 and P 12 values")
    fx, cx, fy, cy = calibration.K[0], calibration.K[2], calibration.K[4], calibration.K[5]
    tx = calibration.P[3]
    baseline = -tx / calibration.P[0] if tx != 0.0 and calibration.P[0] > 0.0 else None
    return Intrinsics(fx, fy, cx, cy, calibration.width, calibration.height, baseline)


class FramePairer:
    """Pairs left and right frames by stamp; releases a frame alone when its partner will not come."""

    def __init__(self) -> None:
        self.pending: dict[str, dict[int, Image]] = {side: {} for side in SIDES}
        self.newest_ns: dict[str, int] = {side: -1 for side in SIDES}

    def add(self, side: str, image: Image) -> None:
        stamp = stamp_ns(image)
        self.pending[side][stamp] = image
        self.newest_ns[side] = max(self.newest_ns[side], stamp)

    def ready(self, now_ns: int, tolerance_ns: int, timeout_ns: int) -> list[Frame]:
        """Frames complete (a pair) or given up waiting for (a single), oldest first."""
        frames = []
        left, right = self.pending["left"], self.pending["right"]
        for stamp in sorted(left):
            match = min(right, key=lambda s: abs(s - stamp), default=None)
            if match is not None and abs(match - stamp) <= tolerance_ns:
                frames.append(Frame(stamp, {"left": left.pop(stamp), "right": right.pop(match)}))
        for side, other in (("left", "right"), ("right", "left")):
            waiting = self.pending[side]
            for stamp in sorted(waiting):
                partner_lost = self.newest_ns[other] > stamp + tolerance_ns
                if partner_lost or now_ns - stamp >= timeout_ns:
                    frames.append(Frame(stamp, {side: waiting.pop(stamp)}))
        return sorted(frames, key=lambda f: f.stamp_ns)


# -- the component -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Reference:
    """The frame the next update is measured from: its usable images by side."""

    stamp_ns: int
    images: dict[str, NDArray[np.uint8]]
    cameras: dict[str, str]


class VisualOdometry(Component):
    """Stereo / optical-flow-only visual odometry on NavCam frames. Rate group: ctrl."""

    rate_group = "ctrl"
    params_type = VisualOdometryParams

    left = Input(Image, depth=4, doc="left NavCam frames (/sim/navcam/left/image)")
    right = Input(Image, depth=4, doc="right NavCam frames (/sim/navcam/right/image)")
    left_calibration = Input(CameraCalibration, doc="/sim/navcam/left/calibration")
    right_calibration = Input(CameraCalibration, doc="/sim/navcam/right/calibration")
    nav_state = Input(NavState, required=False, depth=64, overflow=Overflow.KEEP_LATEST,
                      doc="/nav/state: rover attitude for monocular VO")
    fdir_response = Input(FdirResponse, required=False, doc="/fdir/response: navigation == of_only forces mono")
    fsw_mode = Input(ModeChange, required=False, doc="/fsw/mode: navigation == of_only forces mono")

    motion = Output(VisualMotion, topic="/vo/motion")

    ok = Telemetry(bool, doc="last update succeeded")
    n_inliers = Telemetry(int, doc="features agreeing with the last motion")
    rms_px = Telemetry(float, units="px", doc="reprojection RMS of the last fit")
    mode = Telemetry(str, doc="stereo or of_only")
    success_rate = Telemetry(float, doc="share of successful updates over the last success_window")
    reason = Telemetry(str, doc="why the last update failed ('' when ok)")
    predicted_step_m = Telemetry(float, units="m", doc="camera step predicted by /nav/state and given to stereo "
                                 "VO (sent only for updates that were given one)")

    def __init__(self, name: str, params: Params) -> None:
        super().__init__(name, params)
        assert isinstance(params, VisualOdometryParams)
        self.vo = vo_params(params)
        self.pairer = FramePairer()
        self.attitudes = AttitudeHistory()
        self.calibration: dict[str, Intrinsics] = {}
        self.reference: Reference | None = None
        self.last_images: dict[str, NDArray[np.uint8]] = {}
        self.outcomes: deque[bool] = deque(maxlen=params.success_window)
        self.current_mode = ""
        self.predicted_step = math.nan

    def on_params_changed(self, ctx: StepContext) -> None:
        """The VO tuning and the success window follow the parameters (the newest outcomes are kept)."""
        p = ctx.params
        assert isinstance(p, VisualOdometryParams)
        self.vo = vo_params(p)
        self.outcomes = deque(self.outcomes, maxlen=p.success_window)

    # -- inputs ------------------------------------------------------------------------------------

    def _take_inputs(self, ctx: StepContext) -> None:
        for side, port in (("left", self.left_calibration), ("right", self.right_calibration)):
            calibration = ctx.latest(port)
            if calibration is not None:
                try:
                    self.calibration[side] = intrinsics_from(calibration)
                except ValueError as exc:
                    ctx.event(Severity.WARNING_LO, "vo_bad_calibration", str(exc), side=side)
        for state in ctx.new(self.nav_state):
            self.attitudes.add(stamp_ns(state), state.orientation, state.position, state.velocity)
        for side, image_port in (("left", self.left), ("right", self.right)):
            for image in ctx.new(image_port):
                self.pairer.add(side, image)

    def _forced_of_only(self, ctx: StepContext) -> str:
        """Who asks for optical-flow-only navigation ('' if nobody)."""
        fdir = ctx.latest(self.fdir_response)
        if fdir is not None and fdir.navigation == MODE_OF_ONLY:
            return f"FDIR response {fdir.response} ({fdir.actionpoint or fdir.cause})"
        mode = ctx.latest(self.fsw_mode)
        if mode is not None and mode.navigation == MODE_OF_ONLY:
            return f"mode {mode.mode}"
        return ""

    # -- step --------------------------------------------------------------------------------------

    def step(self, ctx: StepContext) -> None:
        p = ctx.params
        assert isinstance(p, VisualOdometryParams)
        self._take_inputs(ctx)
        forced = self._forced_of_only(ctx)
        frames = self.pairer.ready(ctx.time_ns, round(p.pair_tolerance_s * _NS), round(p.pair_timeout_s * _NS))
        for frame in frames:
            self._on_frame(ctx, p, frame, forced)

    def _usable(self, ctx: StepContext, frame: Frame) -> dict[str, NDArray[np.uint8]]:
        """The frame's images that VO can use: valid mono8, not blank, not frozen (identical to the last)."""
        usable = {}
        for side, image in frame.images.items():
            problem = image_problem(image)
            previous = self.last_images.get(side)
            if not problem:
                data = np.asarray(image.data)
                if previous is not None and np.array_equal(previous, data):
                    problem = "frozen frame (identical to the previous one)"
                self.last_images[side] = data
            if problem:
                ctx.event(Severity.WARNING_LO, "vo_image_unusable", f"{side} NavCam frame unusable: {problem}",
                          side=side, problem=problem)
                continue
            usable[side] = np.asarray(image.data)
        return usable

    def _on_frame(self, ctx: StepContext, p: VisualOdometryParams, frame: Frame, forced: str) -> None:
        reference = self.reference
        if reference is not None and frame.stamp_ns <= reference.stamp_ns:
            return
        if reference is not None and frame.stamp_ns - reference.stamp_ns < round(p.min_interval_s * _NS):
            return
        if p.rest_frames_only and not self._at_rest(p, frame.stamp_ns):
            return
        images = self._usable(ctx, frame)
        cameras = {side: frame.images[side].camera or f"navcam_{side}" for side in images}
        current = Reference(frame.stamp_ns, images, cameras)
        self.reference = current
        if reference is None:
            return
        common = [side for side in SIDES if side in images and side in reference.images]
        if not forced and len(common) == 2:
            mode, side, cause = MODE_STEREO, "left", "both cameras usable"
        elif common:
            mode, side = MODE_OF_ONLY, common[0]
            cause = forced or f"only the {side} camera usable at both frames"
        else:
            mode, side, cause = MODE_OF_ONLY, next(iter(images), "left"), ""
        self._announce_mode(ctx, mode, cause)
        if not common:
            seen = ", ".join(images) or "none"
            result = VOResult.failure(f"no camera usable at both frames (now: {seen}, before: "
                                      f"{', '.join(reference.images) or 'none'})")
        else:
            result = self._run(p, mode, side, reference, current)
        self._publish(ctx, mode, cameras.get(side, f"navcam_{side}"), reference.stamp_ns, frame.stamp_ns, result)

    def _at_rest(self, p: VisualOdometryParams, stamp: int) -> bool:
        """Was the rover still (speed and turn rate below the rest limits) when the frame was taken?
        True when /nav/state does not tell."""
        motion = self.attitudes.motion_at(stamp, round(p.attitude_max_age_s * _NS))
        if motion is None:
            return True
        speed, turn_rate = motion
        return speed < p.rest_speed_m_s and turn_rate < math.radians(p.rest_turn_rate_deg_s)

    def _prior(self, p: VisualOdometryParams, prev_ns: int, curr_ns: int) -> tuple[Array, Array] | None:
        """The camera motion /nav/state predicts between the frames, if it covers both and predicts a
        step of at least ``prior_min_step_m``; else None (VO runs without a prediction)."""
        max_age = round(p.attitude_max_age_s * _NS)
        prev_body, curr_body = self.attitudes.pose_at(prev_ns, max_age), self.attitudes.pose_at(curr_ns, max_age)
        if prev_body is None or curr_body is None:
            return None
        prior = predicted_camera_motion(prev_body, curr_body, p)
        return prior if float(np.linalg.norm(prior[1])) >= p.prior_min_step_m else None

    def _announce_mode(self, ctx: StepContext, mode: str, cause: str) -> None:
        if mode != self.current_mode:
            ctx.event(Severity.ACTIVITY_HI, "vo_mode", f"VO mode {self.current_mode or 'start'} -> {mode}: {cause}",
                      mode=mode, previous=self.current_mode, cause=cause)
            self.current_mode = mode

    def _run(self, p: VisualOdometryParams, mode: str, side: str, prev: Reference, curr: Reference) -> VOResult:
        """One VO update; ordinary bad data becomes a failed result with its reason, never an exception."""
        self.predicted_step = math.nan
        camera = self.calibration.get(side)
        if camera is None:
            return VOResult.failure(f"no calibration received for the {side} NavCam")
        shape = curr.images[side].shape
        if shape != (camera.height, camera.width):
            return VOResult.failure(f"{side} image {shape[1]}x{shape[0]} does not match its calibration "
                                    f"{camera.width}x{camera.height}")
        try:
            if mode == MODE_STEREO:
                baseline = self.calibration["right"].baseline_m if "right" in self.calibration else None
                prior = self._prior(p, prev.stamp_ns, curr.stamp_ns)
                self.predicted_step = math.nan if prior is None else float(np.linalg.norm(prior[1]))
                return stereo_vo(
                    prev.images["left"], prev.images["right"], curr.images["left"], curr.images["right"],
                    fx=camera.fx, fy=camera.fy, cx=camera.cx, cy=camera.cy,
                    baseline=baseline or p.baseline_m, params=self.vo, prior=prior,
                )
            max_age = round(p.attitude_max_age_s * _NS)
            R_prev, R_curr = self.attitudes.at(prev.stamp_ns, max_age), self.attitudes.at(curr.stamp_ns, max_age)
            if R_prev is None or R_curr is None:
                return VOResult.failure("no rover attitude from /nav/state near the frame stamps")
            geometry = mono_geometry(R_prev, R_curr, p, side)
            return mono_ground_vo(
                prev.images[side], curr.images[side], fx=camera.fx, fy=camera.fy, cx=camera.cx, cy=camera.cy,
                camera_height=geometry.height_m, R_level_from_cam_prev=geometry.R_level_from_cam_prev,
                R_level_from_cam_curr=geometry.R_level_from_cam_curr, params=self.vo,
            )
        except ValueError as exc:
            return VOResult.failure(f"bad input: {exc}")

    def _publish(self, ctx: StepContext, mode: str, camera: str, prev_ns: int, curr_ns: int,
                 result: VOResult) -> None:
        ok = bool(result.ok)
        self.outcomes.append(ok)
        cov = np.asarray(result.cov, dtype=np.float64) if ok else np.zeros((6, 6))
        ctx.emit(self.motion, VisualMotion(
            timestamp=Time.from_ns(curr_ns), ok=ok, reason=result.reason, mode=mode, prev_stamp_ns=prev_ns,
            R=[float(v) for v in np.asarray(result.R).ravel()], t=_triple(result.t),
            cov=[float(v) for v in cov.ravel()], n_features=int(result.n_features),
            n_inliers=int(result.n_inliers), camera=camera,
        ))
        if not ok:
            ctx.event(Severity.WARNING_LO, "vo_failed", f"VO update failed ({mode}, {camera}): {result.reason}",
                      reason=result.reason, mode=mode, camera=camera)
        ctx.tlm(self.ok, ok)
        ctx.tlm(self.n_inliers, int(result.n_inliers))
        if math.isfinite(result.rms_px):
            ctx.tlm(self.rms_px, float(result.rms_px))
        ctx.tlm(self.mode, mode)
        ctx.tlm(self.success_rate, sum(self.outcomes) / len(self.outcomes))
        ctx.tlm(self.reason, result.reason)
        if math.isfinite(self.predicted_step):
            ctx.tlm(self.predicted_step_m, self.predicted_step)


def _quadruple(values: Array) -> tuple[float, float, float, float]:
    x, y, z, w = (float(v) for v in np.asarray(values).reshape(4))
    return x, y, z, w


def _triple(values: Array) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in np.asarray(values).reshape(3))
    return x, y, z


__all__ = [
    "MODE_OF_ONLY",
    "MODE_STEREO",
    "AttitudeHistory",
    "FramePairer",
    "VisualOdometry",
    "VisualOdometryParams",
    "body_from_camera",
    "mono_geometry",
    "predicted_camera_motion",
    "rotation_from_quaternion",
]

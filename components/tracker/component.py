"""TargetTracking component: follows the designated science target in NavCam left images.

The operator designates the target by its world position and size (params `target_xy`,
`target_diameter_m`, `target_height_m`, and `target_ground_z_m`; or the `DESIGNATE` command), as picked
in a previous day's images. For every NavCam left frame (`/sim/navcam/left/image`, mono8) the component
looks up the rover's estimated pose at the frame stamp (`/nav/state`, interpolated) and projects the
target through the camera mounting (params; the defaults are the simulator's NavCam preset: left camera
2.0 m above the ground, 0.075 m left of the body x axis, 25 deg down) and the intrinsics of
`/sim/navcam/left/calibration`.

- Designation: when the projected target lies inside the image, `TargetTracker` starts on a box of
  `box_margin` times its projected size (at least `min_box_px`). Give `target_ground_z_m` on rough ground:
  a height error moves the aim point along the line of sight, onto the ground in front of the rock.
- Each frame: the change of the projected position since the previous frame and the ratio of the two
  camera depths (as MER's visual target tracking rescales its template by the rover's motion) are the
  tracker's motion prior (`update(frame, predicted_shift=, predicted_scale=)`).
- Template refresh: a rock's look changes with the viewing angle as the rover closes in, so the template
  is re-cut on the tracked box when the target has grown `template_refresh_scale` times or is seen
  `template_refresh_deg` from another direction; the new box is sized to the target by the tracked scale.
- Re-acquisition: whenever the tracker misses the target (OCCLUDED or LOST) while it is predicted in
  view, the last confirmed look of the target, rescaled by the depth ratio, is searched for near the
  projection; the tracker restarts on the match (on the projection itself before any confirmed look).
  That look is more recent than the tracker's template, so it still matches after a short occlusion on
  the approach, when the template alone can fall below the tracker's re-detection threshold.

Each frame gives a `TargetTrack` on `/tracker/target` (state TRACKING, OCCLUDED or LOST): `range_m` and
`bearing_rad` are the horizontal distance and the azimuth (positive left of the rover's heading) of the
target from the rover body origin. While the target is seen, the range blends the one implied by the box
width (camera depth fx * W / w, W the box's width at the target, `box_margin` * D at designation, placed
along the box centre's ray) with the pose-based one (`visual_range_weight`), and the bearing comes from
the box centre; otherwise both are pose-based. The box-width range is biased by whatever else the box
holds (ground nearer or farther than the rock zooms differently): about +5 to +15 % at 2 m after a 10 m
approach in the simulator's renders. Rate group: ctrl.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass
from typing import Annotated

import cv2
import msgspec
import numpy as np
from numpy.typing import NDArray

from components.frames import body_from_camera, rotation_from_quaternion, stamp_ns, wrap_angle
from components.tracker.params import TrackerParams, TrackState
from components.tracker.tracker import TargetTracker
from components.tracker.validation import BBox
from fsw.component import CommandRefused, Component, Input, Output, Overflow, Telemetry, command
from fsw.context import StepContext
from fsw.msgs.core import Severity
from fsw.msgs.foxglove import Time
from fsw.msgs.nav import NavState, TargetTrack
from fsw.msgs.sensors import CameraCalibration, Image
from fsw.params import Params

Array = NDArray[np.float64]
Gray = NDArray[np.uint8]

_NS = 1_000_000_000
_POSE_HISTORY = 256
_BLANK_RANGE_DN = 8
_FOOTPRINT_SAMPLES = 16
_MIN_APPEARANCE_PX = 6
_NO_BOX: BBox = (0.0, 0.0, 0.0, 0.0)

Positive = Annotated[float, msgspec.Meta(gt=0.0, le=100.0)]


class TargetTrackingParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Designated target, NavCam mounting, and tracking settings (`tracker`: `TrackerParams` overrides)."""

    target_xy: tuple[float, float] | None = None
    """World ENU position (x east, y north) of the target's centre, m; None: nothing designated yet."""
    target_diameter_m: Positive = 0.5
    target_height_m: Positive = 0.25
    target_ground_z_m: float | None = None
    """World height of the ground under the target; None: the rover's own ground height (NavState z)."""
    camera_position_body: tuple[float, float, float] = (0.0, 0.075, 2.0)
    """Optical centre of the left NavCam in the body frame (x fwd, y left, z up; origin on the ground), m."""
    camera_pitch_down_deg: Annotated[float, msgspec.Meta(ge=-90.0, le=90.0)] = 25.0
    box_margin: Annotated[float, msgspec.Meta(ge=1.0, le=4.0)] = 1.3
    """Designation box side / the target's projected size (a rim of ground gives the edges texture)."""
    min_box_px: Annotated[float, msgspec.Meta(ge=4.0, le=1024.0)] = 16.0
    """The designation box is grown to at least this side, so a far target's box holds enough corners."""
    min_target_px: Annotated[float, msgspec.Meta(ge=1.0, le=1024.0)] = 6.0
    """Targets projecting narrower than this (fx * D / depth) are not designated yet: too far."""
    edge_margin_px: Annotated[float, msgspec.Meta(ge=0.0, le=256.0)] = 2.0
    """The designation box must lie this far inside the image."""
    pose_max_age_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.5
    """How far from the nearest /nav/state sample a frame stamp may be."""
    visual_range_weight: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.5
    """Weight of the box-width range against the pose-based range while the target is seen."""
    appearance_min_confidence: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.7
    """Tracker confidence needed to remember a frame's look of the target for re-acquisition."""
    reacquire_ncc: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.6
    """Correlation the remembered look must reach near the projection to restart the tracker."""
    reacquire_search_px: Annotated[int, msgspec.Meta(ge=0, le=1024)] = 24
    """How far from the projection the remembered look is searched for (pose error allowance), px."""
    template_refresh_scale: Annotated[float, msgspec.Meta(gt=1.0, le=10.0)] | None = 1.5
    """Re-cut the template when the target's size has changed this much since it was cut (the rock's
    look changes with the viewing angle as the rover closes in); None: never."""
    template_refresh_deg: Annotated[float, msgspec.Meta(gt=0.0, le=90.0)] | None = 8.0
    """Re-cut the template when the target is seen from this much another direction (pose-based) since
    it was cut: close in, the view of a rock changes faster than its size; None: never."""
    tracker: dict[str, bool | int | float | str] = {}

    def __post_init__(self) -> None:
        tracker_params(self)
        checked: dict[str, tuple[float, ...] | float | None] = {
            "target_xy": self.target_xy, "target_ground_z_m": self.target_ground_z_m,
            "camera_position_body": self.camera_position_body}
        for name, value in checked.items():
            numbers = (value,) if isinstance(value, float | int) else value or ()
            if not all(math.isfinite(v) for v in numbers):
                raise ValueError(f"{name}: must be finite, got {value!r}")


def tracker_params(params: TargetTrackingParams) -> TrackerParams:
    """The tracker settings: defaults with the `tracker` overrides; ValueError naming a bad or unknown field."""
    known = {f.name: f for f in dataclasses.fields(TrackerParams)}
    values: dict[str, bool | int | float | str] = {}
    for name, value in params.tracker.items():
        if name not in known:
            raise ValueError(f"tracker.{name}: unknown tracker parameter (known: {', '.join(known)})")
        default = getattr(TrackerParams, name)
        whole = isinstance(value, float) and value.is_integer()
        is_int = isinstance(default, int) and not isinstance(default, bool)
        values[name] = int(value) if is_int and whole else value
    return TrackerParams(**values)  # type: ignore[arg-type]


def designated_target(params: TargetTrackingParams) -> Target | None:
    """The target the parameters designate (None: none yet)."""
    if params.target_xy is None:
        return None
    return Target(params.target_xy[0], params.target_xy[1], params.target_diameter_m, params.target_height_m,
                  params.target_ground_z_m)


class DesignateArgs(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A new target: world position, size, and optionally the ground height under it."""

    x: float
    y: float
    diameter_m: Positive = 0.5
    height_m: Positive = 0.25
    ground_z_m: float | None = None


# -- geometry ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the rectified left NavCam (from a CameraCalibration's K)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @staticmethod
    def from_calibration(calibration: CameraCalibration) -> Intrinsics:
        """Read K; ValueError naming what is wrong with it."""
        K = calibration.K
        if len(K) != 9 or not all(math.isfinite(v) for v in K):
            raise ValueError(f"calibration {calibration.frame_id!r}: K needs 9 finite values, got {len(K)}")
        if not (K[0] > 0 and K[4] > 0) or calibration.width < 1 or calibration.height < 1:
            raise ValueError(f"calibration {calibration.frame_id!r}: fx, fy, width and height must be > 0")
        return Intrinsics(K[0], K[4], K[2], K[5], calibration.width, calibration.height)


@dataclass(frozen=True, eq=False)
class Mounting:
    """Where the camera sits on the body: optical centre (body frame, m) and body-from-camera rotation."""

    position_body: Array
    R_body_from_cam: Array

    @staticmethod
    def from_params(params: TargetTrackingParams) -> Mounting:
        return Mounting(np.asarray(params.camera_position_body, dtype=np.float64),
                        body_from_camera(math.radians(params.camera_pitch_down_deg)))


@dataclass(frozen=True, eq=False)
class RoverPose:
    """The rover's estimated pose: body origin in world ENU (m) and world-from-body rotation."""

    position: Array
    R_world_from_body: Array

    @property
    def yaw(self) -> float:
        """Heading of the body x axis, counter-clockwise from east."""
        return math.atan2(float(self.R_world_from_body[1, 0]), float(self.R_world_from_body[0, 0]))

    def camera(self, mounting: Mounting) -> tuple[Array, Array]:
        """World-from-camera rotation and the camera's optical centre in world."""
        R_wc = self.R_world_from_body @ mounting.R_body_from_cam
        return R_wc, self.position + self.R_world_from_body @ mounting.position_body

    def heading_frame(self, vector_world: Array) -> tuple[float, float]:
        """Horizontal length and bearing (positive left of the heading) of a world vector."""
        return (math.hypot(float(vector_world[0]), float(vector_world[1])),
                wrap_angle(math.atan2(float(vector_world[1]), float(vector_world[0])) - self.yaw))


def project_points(points_world: Array, pose: RoverPose, mounting: Mounting, camera: Intrinsics) -> Array:
    """World points (N, 3) to (N, 3) rows of pixel u, v and camera depth z (u = v = nan where z <= 0)."""
    R_wc, centre = pose.camera(mounting)
    cam = (np.asarray(points_world, dtype=np.float64).reshape(-1, 3) - centre) @ R_wc
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(z > 0, camera.fx * cam[:, 0] / z + camera.cx, np.nan)
        v = np.where(z > 0, camera.fy * cam[:, 1] / z + camera.cy, np.nan)
    return np.column_stack([u, v, z])


@dataclass(frozen=True)
class Target:
    """The designated target: a rock of `diameter_m` x `height_m` standing at (x, y) in world ENU."""

    x: float
    y: float
    diameter_m: float
    height_m: float
    ground_z_m: float | None = None

    def centre(self, rover: RoverPose) -> Array:
        """The target's reference point: half its height above the ground under it."""
        ground = self.ground_z_m if self.ground_z_m is not None else float(rover.position[2])
        return np.array([self.x, self.y, ground + 0.5 * self.height_m])

    def outline(self, rover: RoverPose) -> Array:
        """Points outlining the rock as a dome (N, 3): its footprint circle on the ground and its apex."""
        centre = self.centre(rover)
        angles = np.linspace(0.0, 2.0 * math.pi, _FOOTPRINT_SAMPLES, endpoint=False)
        ring = np.column_stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)]) * (0.5 * self.diameter_m)
        half = np.array([0.0, 0.0, 0.5 * self.height_m])
        return np.vstack([centre + ring - half, centre + half])


@dataclass(frozen=True)
class Projection:
    """Where the pose says the target is: centre pixel, camera depth, the target's own projected width
    (fx * D / depth) and height, the designation box, the pose-based range and bearing, and the world
    direction it is seen from (unit vector, camera to target)."""

    u: float
    v: float
    depth_m: float
    target_px: tuple[float, float]
    box: BBox
    range_m: float
    bearing_rad: float
    view: tuple[float, float, float]

    def in_view(self, camera: Intrinsics, edge_px: float, min_target_px: float) -> bool:
        """The target is wide enough and its box lies inside the image with `edge_px` to spare."""
        return self.target_px[0] >= min_target_px and box_inside(self.box, camera, edge_px)


def box_inside(box: BBox, camera: Intrinsics, edge_px: float) -> bool:
    """The box lies inside the image with `edge_px` to spare."""
    x, y, w, h = box
    return x >= edge_px and y >= edge_px and x + w <= camera.width - edge_px and y + h <= camera.height - edge_px


def view_change_deg(a: tuple[float, float, float], b: tuple[float, float, float]) -> float:
    """Angle between two unit viewing directions, degrees."""
    return math.degrees(math.acos(max(-1.0, min(1.0, float(np.dot(a, b))))))


def project_target(target: Target, pose: RoverPose, mounting: Mounting, camera: Intrinsics,
                   box_margin: float, min_box_px: float) -> Projection | None:
    """Project the target into the image; None when any part of it is behind the camera.

    The box is centred on the reference point's pixel: `box_margin` times the target's projected width
    (fx * D / depth) and its dome outline's vertical extent (twice the larger half), each at least
    `min_box_px`.
    """
    centre = target.centre(pose)
    u, v, depth = (float(c) for c in project_points(centre, pose, mounting, camera)[0])
    outline = project_points(target.outline(pose), pose, mounting, camera)
    if not depth > 0 or not np.all(outline[:, 2] > 0):
        return None
    target_w = camera.fx * target.diameter_m / depth
    target_h = 2.0 * float(np.max(np.abs(outline[:, 1] - v)))
    width, height = max(min_box_px, box_margin * target_w), max(min_box_px, box_margin * target_h)
    range_m, bearing = pose.heading_frame(centre - pose.position)
    sight = centre - pose.camera(mounting)[1]
    vx, vy, vz = (float(c) for c in sight / np.linalg.norm(sight))
    return Projection(u, v, depth, (target_w, target_h), (u - width / 2.0, v - height / 2.0, width, height),
                      range_m, bearing, (vx, vy, vz))


def visual_range_bearing(box: BBox, box_width_m: float, camera: Intrinsics, mounting: Mounting,
                         pose: RoverPose | None) -> tuple[float, float]:
    """Range and bearing of the target from its box: the camera depth from the box width (the box spans
    `box_width_m` at the target: depth = fx * box_width_m / w), the direction from the box centre.

    With a pose the horizontal is the world's; without one, the body's x-y plane.
    """
    x, y, w, h = box
    depth = camera.fx * box_width_m / w
    u, v = x + w / 2.0, y + h / 2.0
    point_cam = depth * np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
    point_body = mounting.R_body_from_cam @ point_cam + mounting.position_body
    if pose is None:
        return math.hypot(point_body[0], point_body[1]), math.atan2(point_body[1], point_body[0])
    return pose.heading_frame(pose.R_world_from_body @ point_body)


class PoseHistory:
    """Recent rover poses (stamp, position, quaternion), looked up at frame stamps by interpolation."""

    def __init__(self, size: int = _POSE_HISTORY) -> None:
        self.samples: deque[tuple[int, Array, Array]] = deque(maxlen=size)

    def add(self, stamp_ns: int, position: tuple[float, float, float],
            quaternion: tuple[float, float, float, float]) -> None:
        """Keep a sample; unusable ones (non-finite, zero quaternion, not newer than the last) are skipped."""
        p = np.asarray(position, dtype=np.float64)
        q = np.asarray(quaternion, dtype=np.float64)
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q)) and np.linalg.norm(q) > 1e-9):
            return
        if self.samples and stamp_ns <= self.samples[-1][0]:
            return
        self.samples.append((stamp_ns, p, q / np.linalg.norm(q)))

    def at(self, stamp_ns: int, max_age_ns: int) -> RoverPose | None:
        """The pose at `stamp_ns` (linear in position, normalised linear in the quaternion), or None when
        no sample lies within `max_age_ns` of it."""
        if not self.samples:
            return None
        stamps = [s for s, _, _ in self.samples]
        i = int(np.searchsorted(stamps, stamp_ns))
        if i == 0 or i == len(stamps):
            stamp, p, q = self.samples[0 if i == 0 else -1]
            if abs(stamp_ns - stamp) > max_age_ns:
                return None
            return RoverPose(p, rotation_from_quaternion(_quadruple(q)))
        (s0, p0, q0), (s1, p1, q1) = self.samples[i - 1], self.samples[i]
        if min(stamp_ns - s0, s1 - stamp_ns) > max_age_ns:
            return None
        if q0 @ q1 < 0.0:
            q1 = -q1
        w = (stamp_ns - s0) / (s1 - s0)
        return RoverPose((1.0 - w) * p0 + w * p1, rotation_from_quaternion(_quadruple((1.0 - w) * q0 + w * q1)))


# -- re-acquisition ----------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Appearance:
    """The target's last confirmed look: the box's pixels, the camera depth it was seen at, and how far
    the box centre sat from the projection then (px; a pose or designation error that persists)."""

    crop: Gray
    depth_m: float
    offset_px: tuple[float, float]


def remember(frame: Gray, box: BBox, projection: Projection) -> Appearance | None:
    """Cut the box out of the frame (None when it is too small or reaches outside)."""
    x, y, w, h = box
    x0, y0, x1, y1 = round(x), round(y), round(x + w), round(y + h)
    rows, cols = frame.shape
    if x0 < 0 or y0 < 0 or x1 > cols or y1 > rows or min(x1 - x0, y1 - y0) < _MIN_APPEARANCE_PX:
        return None
    offset = ((x0 + x1) / 2.0 - projection.u, (y0 + y1) / 2.0 - projection.v)
    return Appearance(np.array(frame[y0:y1, x0:x1]), projection.depth_m, offset)


def find_again(frame: Gray, appearance: Appearance, projection: Projection, search_px: int,
               min_score: float) -> tuple[BBox, float] | None:
    """Search the remembered look, rescaled by the depth ratio, within `search_px` of where it sat
    relative to the projection when it was seen (that offset rescaled too).

    Returns the matched box and its correlation, or None when nothing correlates at `min_score`.
    """
    scale = appearance.depth_m / projection.depth_m
    cu = projection.u + scale * appearance.offset_px[0]
    cv = projection.v + scale * appearance.offset_px[1]
    rows, cols = appearance.crop.shape
    w, h = max(1, round(cols * scale)), max(1, round(rows * scale))
    if min(w, h) < _MIN_APPEARANCE_PX:
        return None
    template = cv2.resize(appearance.crop, (w, h), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    if float(template.std()) < 1.0:
        return None
    frame_rows, frame_cols = frame.shape
    x0 = max(0, math.floor(cu - w / 2.0 - search_px))
    y0 = max(0, math.floor(cv - h / 2.0 - search_px))
    x1 = min(frame_cols, math.ceil(cu + w / 2.0 + search_px) + 1)
    y1 = min(frame_rows, math.ceil(cv + h / 2.0 + search_px) + 1)
    if x1 - x0 < w or y1 - y0 < h:
        return None
    scores = cv2.matchTemplate(frame[y0:y1, x0:x1], template, cv2.TM_CCOEFF_NORMED)
    _, best, _, (px, py) = cv2.minMaxLoc(scores)
    if best < min_score:
        return None
    return (float(x0 + px), float(y0 + py), float(w), float(h)), float(best)


# -- frames ------------------------------------------------------------------------------------------


def image_problem(image: Image, camera: Intrinsics) -> str:
    """'' if the image is a usable mono8 frame of the calibrated size, else what is wrong with it."""
    data = image.data
    if image.encoding != "mono8":
        return f"encoding {image.encoding!r} is not mono8"
    if not isinstance(data, np.ndarray) or data.dtype != np.uint8 or data.ndim != 2:
        return f"data must be a 2-D uint8 array, got {getattr(data, 'dtype', type(data).__name__)}"
    if data.shape != (camera.height, camera.width):
        return f"image {data.shape[1]}x{data.shape[0]} does not match its calibration {camera.width}x{camera.height}"
    if int(data.max()) - int(data.min()) < _BLANK_RANGE_DN:
        return "blank frame (no contrast)"
    return ""


@dataclass(frozen=True)
class FrameResult:
    """What one frame gave: the tracker's verdict and box, and how a (re)start happened ('' if none)."""

    ok: bool
    state: TrackState
    box: BBox
    confidence: float
    started: str = ""


# -- the component -----------------------------------------------------------------------------------


class TargetTracking(Component):
    """Follows the designated science target in NavCam left images. Rate group: ctrl."""

    rate_group = "ctrl"
    params_type = TargetTrackingParams

    image = Input(Image, depth=4, doc="left NavCam frames (/sim/navcam/left/image)")
    calibration = Input(CameraCalibration, doc="/sim/navcam/left/calibration")
    nav_state = Input(NavState, depth=64, overflow=Overflow.KEEP_LATEST, doc="/nav/state: the rover's pose")

    target = Output(TargetTrack, topic="/tracker/target")

    ok = Telemetry(bool, doc="target measured in the last frame")
    state = Telemetry(str, doc="TRACKING, OCCLUDED or LOST")
    range_m = Telemetry(float, units="m", doc="horizontal range from the rover to the target")
    confidence = Telemetry(float, doc="template correlation of the last frame, 0..1")
    centre_error_px = Telemetry(float, units="px",
                                doc="distance of the box centre from the projected target, unless LOST (diagnostic)")

    def __init__(self, name: str, params: Params) -> None:
        super().__init__(name, params)
        p = self.p
        self.tracker_settings = tracker_params(p)
        self.mounting = Mounting.from_params(p)
        self.designated = designated_target(p)
        self.goal: Target | None = self.designated
        self.poses = PoseHistory()
        self.camera: Intrinsics | None = None
        self._reset_track()

    @property
    def p(self) -> TargetTrackingParams:
        """The parameters in force (a SET_PARAM replaces `params`; nothing keeps a copy)."""
        assert isinstance(self.params, TargetTrackingParams)
        return self.params

    def on_params_changed(self, ctx: StepContext) -> None:
        """New mounting at once; a new designation (target_*) or new tracker settings restart the track
        on the next frame, as DESIGNATE does."""
        p = self.p
        self.mounting = Mounting.from_params(p)
        settings, designated = tracker_params(p), designated_target(p)
        why = []
        if designated != self.designated:
            self.designated = self.goal = designated
            why.append("target designated by parameter")
        if settings != self.tracker_settings:
            self.tracker_settings = settings
            why.append("tracker settings changed")
        if why:
            self._reset_track()
            ctx.event(Severity.ACTIVITY_LO, "target_track_restarted", f"track restarts: {', '.join(why)}")

    def _reset_track(self) -> None:
        self.tracker: TargetTracker | None = None
        self.previous: Projection | None = None
        self.appearance: Appearance | None = None
        self.box_width_m = 0.0
        self.cut_view: tuple[float, float, float] | None = None
        self.last_state = TrackState.LOST
        self.ever_tracked = False

    @command("DESIGNATE", DesignateArgs)
    def designate(self, ctx: StepContext, args: DesignateArgs) -> str:
        """Track a new target (world position and size); the old track is dropped."""
        if not all(math.isfinite(v) for v in (args.x, args.y, args.ground_z_m or 0.0)):
            raise CommandRefused("DESIGNATE: x, y and ground_z_m must be finite")
        self.goal = Target(args.x, args.y, args.diameter_m, args.height_m, args.ground_z_m)
        self._reset_track()
        return f"target designated at ({args.x:.2f}, {args.y:.2f}), {args.diameter_m:.2f} m"

    # -- inputs ------------------------------------------------------------------------------------

    def step(self, ctx: StepContext) -> None:
        for calibration in ctx.new(self.calibration)[-1:]:
            try:
                self.camera = Intrinsics.from_calibration(calibration)
            except ValueError as exc:
                ctx.event(Severity.WARNING_LO, "tracker_bad_calibration", str(exc))
        for state in ctx.new(self.nav_state):
            self.poses.add(stamp_ns(state), state.position, state.orientation)
        for image in ctx.new(self.image):
            self._on_image(ctx, image)

    def _on_image(self, ctx: StepContext, image: Image) -> None:
        p = self.p
        camera = self.camera
        if camera is None:
            ctx.event(Severity.WARNING_LO, "tracker_no_calibration", "NavCam frame skipped: no calibration yet")
            return
        problem = image_problem(image, camera)
        if problem:
            ctx.event(Severity.WARNING_LO, "tracker_bad_image", f"NavCam frame skipped: {problem}", problem=problem)
            return
        goal = self.goal
        if goal is None:
            return
        frame = np.asarray(image.data)
        pose = self.poses.at(stamp_ns(image), round(p.pose_max_age_s * _NS))
        projection = None
        if pose is not None:
            projection = project_target(goal, pose, self.mounting, camera, p.box_margin, p.min_box_px)
        visible = projection is not None and projection.in_view(camera, p.edge_margin_px, p.min_target_px)
        if self.tracker is None:
            result = self._designate(ctx, frame, projection, visible)
        else:
            result = self._update(ctx, frame, projection, visible)
        self.previous = projection
        self._remember(frame, result, projection)
        self._announce(ctx, result, out_of_view=pose is not None and not visible)
        self._publish(ctx, image, result, goal, camera, pose, projection)

    # -- tracking ------------------------------------------------------------------------------------

    def _start(self, ctx: StepContext, frame: Gray, box: BBox, box_width_m: float, how: str,
               projection: Projection | None) -> FrameResult | None:
        """A fresh tracker on `box`, which spans `box_width_m` at the target (what turns box widths into
        ranges); None (and an event) when the box cannot be tracked. The viewing direction of the cut
        is kept for `template_refresh_deg`."""
        tracker = TargetTracker(self.tracker_settings)
        try:
            tracker.init(frame, box)
        except ValueError as exc:
            ctx.event(Severity.WARNING_LO, "target_start_failed", f"cannot start tracking ({how}): {exc}",
                      method=how, reason=str(exc))
            return None
        self.tracker = tracker
        self.box_width_m = box_width_m
        self.cut_view = projection.view if projection is not None else None
        return FrameResult(True, TrackState.TRACKING, box, tracker.confidence, how)

    def _designate(self, ctx: StepContext, frame: Gray, projection: Projection | None, visible: bool) -> FrameResult:
        """Start on the projected box when the target is in view; the pose gives the box's width in metres.
        Otherwise the result is LOST, with the projected box (if any) as where the target should be."""
        camera = self.camera
        if projection is not None and visible and camera is not None:
            width_m = projection.box[2] * projection.depth_m / camera.fx
            started = self._start(ctx, frame, projection.box, width_m, "designation", projection)
            if started is not None:
                return started
        return FrameResult(False, TrackState.LOST, projection.box if projection is not None else _NO_BOX, 0.0)

    def _update(self, ctx: StepContext, frame: Gray, projection: Projection | None, visible: bool) -> FrameResult:
        """One tracker update with the rover-motion prior; re-acquisition when it has lost the target.
        A LOST result carries the projected box (where the target should be) when there is one."""
        tracker = self.tracker
        assert tracker is not None
        shift: tuple[float, float] | None = None
        scale: float | None = None
        if projection is not None and self.previous is not None:
            shift = (projection.u - self.previous.u, projection.v - self.previous.v)
            scale = self.previous.depth_m / projection.depth_m
        try:
            ok, box = tracker.update(frame, predicted_shift=shift, predicted_scale=scale)
        except ValueError as exc:
            ctx.event(Severity.WARNING_LO, "target_track_reset", f"tracker reset: {exc}", reason=str(exc))
            self.tracker = None
            return self._designate(ctx, frame, projection, visible)
        if tracker.state is not TrackState.TRACKING and visible and projection is not None:
            restarted = self._reacquire(ctx, frame, projection)
            if restarted is not None:
                return restarted
        why = self._template_outgrown(tracker, box, projection) if ok else ""
        new_box, width_m = self._refit_box(box, projection)
        camera = self.camera
        if why and camera is not None and box_inside(new_box, camera, self.p.edge_margin_px):
            refreshed = self._start(ctx, frame, new_box, width_m, "refresh", projection)
            if refreshed is not None:
                ctx.event(Severity.DIAGNOSTIC, "target_template_refreshed", f"template re-cut: {why}",
                          box=list(new_box))
                return dataclasses.replace(refreshed, confidence=tracker.confidence, started="")
        if tracker.state is TrackState.LOST and projection is not None:
            box = projection.box
        return FrameResult(ok, tracker.state, box, tracker.confidence)

    def _refit_box(self, box: BBox, projection: Projection | None) -> tuple[BBox, float]:
        """The box for a new template: on the tracked centre, sized to the target as the tracked box's
        scale says (the designation box of a far target holds mostly ground, whose look changes
        differently from the rock's), with the aspect the viewing geometry gives; and its width in metres.
        Without a projection the tracked box is kept."""
        camera = self.camera
        goal = self.goal
        if projection is None or camera is None or goal is None:
            return box, self.box_width_m
        p = self.p
        x, y, w, h = box
        target_px = goal.diameter_m * w / self.box_width_m
        aspect = projection.target_px[1] / projection.target_px[0]
        new_w = max(p.min_box_px, p.box_margin * target_px)
        new_h = max(p.min_box_px, p.box_margin * target_px * aspect)
        cx, cy = x + w / 2.0, y + h / 2.0
        return (cx - new_w / 2.0, cy - new_h / 2.0, new_w, new_h), self.box_width_m * new_w / w

    def _template_outgrown(self, tracker: TargetTracker, box: BBox, projection: Projection | None) -> str:
        """Why the template should be re-cut now ('' if not): the target's size has changed by
        `template_refresh_scale`, or it is seen from `template_refresh_deg` another direction, since the
        cut; only while the match is confident and the box lies inside the image."""
        p, camera = self.p, self.camera
        if camera is None or tracker.confidence < p.appearance_min_confidence or not box_inside(box, camera,
                                                                                                  p.edge_margin_px):
            return ""
        if p.template_refresh_scale is not None and abs(math.log(tracker.scale)) >= math.log(p.template_refresh_scale):
            return f"size changed {tracker.scale:.2f} x"
        if p.template_refresh_deg is not None and projection is not None and self.cut_view is not None:
            turned = view_change_deg(projection.view, self.cut_view)
            if turned >= p.template_refresh_deg:
                return f"seen {turned:.1f} deg from another direction"
        return ""

    def _reacquire(self, ctx: StepContext, frame: Gray, projection: Projection) -> FrameResult | None:
        """Restart where the remembered look matches near the projection (or on the projection itself
        when the target was never confirmed)."""
        if self.appearance is None:
            return self._designate(ctx, frame, projection, True)
        found = find_again(frame, self.appearance, projection, self.p.reacquire_search_px, self.p.reacquire_ncc)
        if found is None:
            return None
        box, score = found
        started = self._start(ctx, frame, box, self.box_width_m, "appearance", projection)
        return dataclasses.replace(started, confidence=score) if started is not None else None

    def _remember(self, frame: Gray, result: FrameResult, projection: Projection | None) -> None:
        """Keep the target's look of a confidently tracked frame, with the depth it was seen at."""
        if not result.ok or projection is None or result.confidence < self.p.appearance_min_confidence:
            return
        seen = remember(frame, result.box, projection)
        if seen is not None:
            self.appearance = seen

    # -- output --------------------------------------------------------------------------------------

    def _announce(self, ctx: StepContext, result: FrameResult, *, out_of_view: bool) -> None:
        """Events on state changes: acquired, re-acquired (and how), occluded, lost (and why)."""
        before, now = self.last_state, result.state
        first = now is TrackState.TRACKING and not self.ever_tracked
        self.last_state = now
        self.ever_tracked = self.ever_tracked or now is TrackState.TRACKING
        if first:
            ctx.event(Severity.ACTIVITY_HI, "target_acquired", "science target acquired at its designated position",
                      box=list(result.box))
        elif now is TrackState.TRACKING and before is not TrackState.TRACKING:
            how = result.started or "tracker"
            ctx.event(Severity.ACTIVITY_HI, "target_reacquired", f"science target re-acquired ({how})",
                      method=how, box=list(result.box), confidence=result.confidence)
        elif now is TrackState.OCCLUDED and before is TrackState.TRACKING:
            ctx.event(Severity.ACTIVITY_LO, "target_occluded", "science target not seen: predicting its position")
        elif now is TrackState.LOST and before is not TrackState.LOST:
            cause = "predicted out of view" if out_of_view else "not seen for too long"
            ctx.event(Severity.WARNING_LO, "target_lost", f"science target lost: {cause}", cause=cause)

    def _publish(self, ctx: StepContext, image: Image, result: FrameResult, goal: Target, camera: Intrinsics,
                 pose: RoverPose | None, projection: Projection | None) -> None:
        """The frame's TargetTrack (range and bearing from the box while seen, else from the pose) and
        telemetry."""
        p = self.p
        range_m, bearing = math.inf, 0.0
        if projection is not None:
            range_m, bearing = projection.range_m, projection.bearing_rad
        elif pose is not None:
            range_m, bearing = pose.heading_frame(goal.centre(pose) - pose.position)
        if result.ok and result.box[2] > 0:
            seen_range, bearing = visual_range_bearing(result.box, self.box_width_m, camera, self.mounting, pose)
            weight = p.visual_range_weight if math.isfinite(range_m) else 1.0
            range_m = weight * seen_range + (1.0 - weight) * range_m
        ctx.emit(self.target, TargetTrack(timestamp=Time.from_ns(stamp_ns(image)), ok=result.ok,
                                          state=result.state.name, bbox=result.box, confidence=result.confidence,
                                          range_m=range_m, bearing_rad=bearing))
        ctx.tlm(self.ok, result.ok)
        ctx.tlm(self.state, result.state.name)
        ctx.tlm(self.confidence, result.confidence)
        if math.isfinite(range_m):
            ctx.tlm(self.range_m, range_m)
        if projection is not None and result.state is not TrackState.LOST:
            x, y, w, h = result.box
            ctx.tlm(self.centre_error_px, math.hypot(x + w / 2.0 - projection.u, y + h / 2.0 - projection.v))


def _quadruple(values: Array) -> tuple[float, float, float, float]:
    x, y, z, w = (float(v) for v in np.asarray(values).reshape(4))
    return x, y, z, w


__all__ = [
    "Intrinsics",
    "Mounting",
    "PoseHistory",
    "Projection",
    "RoverPose",
    "Target",
    "TargetTracking",
    "TargetTrackingParams",
    "project_points",
    "project_target",
    "visual_range_bearing",
]

"""ExoMars-like six-wheel rover: kinematics on the terrain, wheel slip, rock collisions, stalled motors.

The model is kinematic, not dynamic, because the flight software only needs believable motion and
believable sensor data from it:

- the commanded motion (`LocomotionCommand`: Ackermann drive with speed and curvature, point turn,
  stop) is followed within acceleration limits; this *wheel motion* is what the encoders see;
- the motor controllers have a command watchdog, as real motor drives do: once a command was taken,
  if no new one arrives for `DriveLimits.command_timeout_s` the wheels decelerate to a stop within the
  acceleration limits, speed and turn rate together so the steering angles do not move; the next
  command resumes driving;
- the *true* motion is the wheel motion times (1 - slip), plus a lateral drift down side slopes; slip
  grows with the uphill slope and the soil (bedrock low, regolith moderate, loose sand high, reaching
  100 % at the soil's critical slope);
- the body pose follows the ground: height, roll and pitch come from a least-squares plane through the
  six wheel contact heights, smoothed by a short first-order lag (the suspension);
- a rock taller than the wheels can climb that touches the footprint blocks any motion pushing into it
  and counts as a collision; a stalled motor leaves its wheel still, dragging (more slip, a yaw pull).

Frames: world ENU; body x forward, y left, z up, origin on the ground under the rover centre;
attitude R = Rz(yaw) Ry(pitch) Rx(roll) (`hil_sim.camera.rotation_world_from_body`), so positive pitch
is nose DOWN and positive roll is left side UP.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from fsw.msgs.vehicle import WHEELS, LocomotionCommand
from hil_sim.camera import rotation_world_from_body

FloatArray = np.ndarray

MARS_GRAVITY_M_S2 = 3.721

SOIL_NAMES = ("bedrock", "regolith", "loose_sand")


class TerrainQueries(Protocol):
    """What the rover needs from a terrain (`hil_sim.terrain.Terrain` provides it)."""

    revision: int

    def height_at(self, x: Any, y: Any) -> Any: ...

    def soil_at(self, x: Any, y: Any) -> Any: ...

    def rock_array(self) -> FloatArray: ...


@dataclass(frozen=True)
class RoverGeometry:
    """Wheel layout and mast (metres). Wheel order: FL, FR, ML, MR, RL, RR (`fsw.msgs.vehicle.WHEELS`)."""

    wheel_diameter_m: float = 0.285
    wheel_width_m: float = 0.2
    track_m: float = 1.2
    wheelbase_m: float = 1.3
    mast_height_m: float = 2.0

    def __post_init__(self) -> None:
        for name in ("wheel_diameter_m", "wheel_width_m", "track_m", "wheelbase_m", "mast_height_m"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"RoverGeometry.{name} must be a finite number > 0, got {value}")

    @property
    def wheel_radius_m(self) -> float:
        return 0.5 * self.wheel_diameter_m

    def wheel_positions(self) -> FloatArray:
        """Body-frame (x, y) of the six wheel contact points, shape (6, 2)."""
        half_l, half_t = 0.5 * self.wheelbase_m, 0.5 * self.track_m
        return np.array([[half_l, half_t], [half_l, -half_t], [0.0, half_t], [0.0, -half_t],
                         [-half_l, half_t], [-half_l, -half_t]])

    @property
    def footprint_half_extents(self) -> tuple[float, float]:
        """Half length and half width of the rectangle covered by the wheels (for rock contact)."""
        return 0.5 * (self.wheelbase_m + self.wheel_diameter_m), 0.5 * (self.track_m + self.wheel_width_m)


@dataclass(frozen=True)
class DriveLimits:
    """Locomotion limits, the motor controllers' command watchdog timeout (no command for longer: stop)
    and the suspension's smoothing time constant."""

    max_speed_m_s: float = 0.3
    max_accel_m_s2: float = 0.2
    max_turn_rate_rad_s: float = 0.4
    max_yaw_accel_rad_s2: float = 0.4
    climb_height_m: float = 0.28
    command_timeout_s: float = 1.0
    suspension_tau_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("max_speed_m_s", "max_accel_m_s2", "max_turn_rate_rad_s", "max_yaw_accel_rad_s2",
                     "climb_height_m", "command_timeout_s"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"DriveLimits.{name} must be a finite number > 0, got {value}")
        if not self.suspension_tau_s >= 0:
            raise ValueError(f"DriveLimits.suspension_tau_s must be >= 0, got {self.suspension_tau_s}")


@dataclass(frozen=True)
class SoilTraction:
    """How one soil grips: slip on the flat, the uphill slope at which slip reaches 100 %, how fast the
    rover drifts down a side slope (fraction of wheel speed per unit tan(side slope)), slip noise (std)."""

    base_slip: float
    critical_slope_deg: float
    lateral_gain: float
    slip_noise: float

    def __post_init__(self) -> None:
        if not 0 <= self.base_slip < 1:
            raise ValueError(f"SoilTraction.base_slip must be in [0, 1), got {self.base_slip}")
        if not 0 < self.critical_slope_deg < 90:
            raise ValueError(f"SoilTraction.critical_slope_deg must be in (0, 90), got {self.critical_slope_deg}")
        if self.lateral_gain < 0 or self.slip_noise < 0:
            raise ValueError("SoilTraction.lateral_gain and slip_noise must be >= 0")


@dataclass(frozen=True)
class SlipModel:
    """Slip as a function of soil and slope (an empirical curve in the spirit of Ding et al. and the MER
    slip studies): s = s0 + (1 - s0) (theta / theta_c)^n uphill, a skid (negative slip) downhill."""

    bedrock: SoilTraction = SoilTraction(0.02, 40.0, 0.1, 0.01)
    regolith: SoilTraction = SoilTraction(0.05, 28.0, 0.3, 0.02)
    loose_sand: SoilTraction = SoilTraction(0.12, 20.0, 0.6, 0.04)
    exponent: float = 2.0
    downhill_skid: float = 0.3
    noise_tau_s: float = 1.0
    stall_slip: float = 0.15
    stall_yaw_gain: float = 0.1
    turn_slip_factor: float = 2.0

    def traction(self, soil: int) -> SoilTraction:
        """Traction of a soil code (`hil_sim.terrain.SoilType`: 0 bedrock, 1 regolith, 2 loose sand)."""
        return (self.bedrock, self.regolith, self.loose_sand)[min(max(int(soil), 0), 2)]

    def longitudinal_slip(self, soil: int, uphill_rad: float) -> float:
        """Slip ratio 1 - v_true / v_wheel on `soil` for the slope along the direction of travel
        (positive = uphill), in [-0.5, 1]."""
        traction = self.traction(soil)
        base = traction.base_slip
        ratio = uphill_rad / math.radians(traction.critical_slope_deg)
        if ratio >= 0:
            slip = base + (1.0 - base) * ratio**self.exponent
        else:
            down = min(-ratio, 1.0)
            slip = base * (1.0 - down) - self.downhill_skid * down
        return min(1.0, max(-0.5, slip))

    def mean_over_wheels(self, soils: list[int], uphill_rad: float) -> tuple[float, float, float, float]:
        """Average over the wheels' soils of (longitudinal slip, lateral gain, slip noise, flat-ground slip)."""
        n = len(soils)
        slip = lateral = noise = base = 0.0
        per_code: dict[int, tuple[SoilTraction, float]] = {}
        for code in soils:
            known = per_code.get(code)
            if known is None:
                known = per_code[code] = (self.traction(code), self.longitudinal_slip(code, uphill_rad))
            traction, wheel_slip = known
            slip += wheel_slip
            lateral += traction.lateral_gain
            noise += traction.slip_noise
            base += traction.base_slip
        return slip / n, lateral / n, noise / n, base / n


@dataclass(frozen=True)
class Collision:
    """A rock too tall to climb blocked the rover: when, which rock, where the rover was."""

    t: float
    rock_x: float
    rock_y: float
    rock_diameter: float
    rock_height: float
    x: float
    y: float

    def to_dict(self) -> dict[str, float]:
        return {"t": round(self.t, 3), "rock_x": round(self.rock_x, 3), "rock_y": round(self.rock_y, 3),
                "rock_diameter": round(self.rock_diameter, 3), "rock_height": round(self.rock_height, 3),
                "x": round(self.x, 3), "y": round(self.y, 3)}


@dataclass
class RoverState:
    """True pose and motion. `wheel_*` is the commanded motion the wheels execute (what the encoders see);
    `speed_m_s`, `lateral_m_s`, `yaw_rate_rad_s` the true body motion."""

    t: float = 0.0
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    yaw: float = 0.0
    pitch: float = 0.0
    roll: float = 0.0
    terrain_pitch: float = 0.0
    terrain_roll: float = 0.0
    wheel_speed_m_s: float = 0.0
    wheel_yaw_rate_rad_s: float = 0.0
    speed_m_s: float = 0.0
    lateral_m_s: float = 0.0
    yaw_rate_rad_s: float = 0.0
    slip: float = 0.0
    blocked: bool = False
    soil: int = 1
    velocity_world: FloatArray = field(default_factory=lambda: np.zeros(3))
    accel_world: FloatArray = field(default_factory=lambda: np.zeros(3))
    omega_body: FloatArray = field(default_factory=lambda: np.zeros(3))


def wrap_angle(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _approach(current: float, target: float, max_step: float) -> float:
    return current + max(-max_step, min(max_step, target - current))


def wheel_kinematics(wheel_xy: FloatArray, speed_m_s: float, yaw_rate_rad_s: float,
                     previous_steering: FloatArray) -> tuple[FloatArray, FloatArray]:
    """All-wheel-steered rover: each wheel's ground velocity is v + omega x r_i. Returns (signed wheel
    ground speeds m/s, steering angles rad in [-pi/2, pi/2], positive = turned left). With no motion the
    wheels keep their steering."""
    vx = speed_m_s - yaw_rate_rad_s * wheel_xy[:, 1]
    vy = yaw_rate_rad_s * wheel_xy[:, 0]
    magnitude = np.hypot(vx, vy)
    moving = magnitude > 1e-9
    angle = np.arctan2(vy, vx)
    backwards = np.abs(angle) > 0.5 * math.pi + 1e-12
    steering = np.where(backwards, angle - np.sign(angle) * math.pi, angle)
    speeds = np.where(backwards, -magnitude, magnitude)
    steering = np.where(moving, steering, previous_steering)
    return speeds, steering


def plane_fit_matrix(wheel_xy: FloatArray) -> FloatArray:
    """Least-squares operator (3, 6): contact heights -> (z at the body origin, dz/dx_body, dz/dy_body)."""
    design = np.column_stack([np.ones(len(wheel_xy)), wheel_xy[:, 0], wheel_xy[:, 1]])
    return np.linalg.pinv(design)


def attitude_from_plane(dz_dx: float, dz_dy: float) -> tuple[float, float]:
    """(pitch, roll) of a body lying on the plane z = a + dz_dx x_b + dz_dy y_b (yaw-aligned axes):
    pitch = -atan(dz_dx) (nose down positive), roll = asin(dz_dy / |n|) (left side up positive)."""
    norm = math.sqrt(1.0 + dz_dx * dz_dx + dz_dy * dz_dy)
    return -math.atan(dz_dx), math.asin(dz_dy / norm)


def rotation_log(R: FloatArray) -> FloatArray:
    """Rotation vector of a rotation matrix (small-angle safe)."""
    cos_angle = max(-1.0, min(1.0, 0.5 * (float(np.trace(R)) - 1.0)))
    angle = math.acos(cos_angle)
    skew = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-6:
        return 0.5 * skew
    return skew * (angle / (2.0 * math.sin(angle)))


def footprint_penetration(rocks: FloatArray, x: float, y: float, yaw: float,
                          half_extents: tuple[float, float]) -> FloatArray:
    """How deep each rock's footprint disc (rows x, y, diameter, height) reaches into the rover's
    footprint rectangle at pose (x, y, yaw), metres; <= 0 means no contact."""
    if len(rocks) == 0:
        return np.zeros(0)
    c, s = math.cos(yaw), math.sin(yaw)
    dx = rocks[:, 0] - x
    dy = rocks[:, 1] - y
    local = np.column_stack([c * dx + s * dy, -s * dx + c * dy])
    q = np.abs(local) - np.array(half_extents)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(np.max(q, axis=1), 0.0)
    return 0.5 * rocks[:, 2] - (outside + inside)


class Rover:
    """The simulated rover on a terrain. `command` sets what to do, `step` advances time."""

    def __init__(self, terrain: TerrainQueries, *, x: float = 0.0, y: float = 0.0, yaw: float = 0.0,
                 geometry: RoverGeometry | None = None, limits: DriveLimits | None = None,
                 slip_model: SlipModel | None = None, rng: np.random.Generator | None = None,
                 slip_noise: bool = True) -> None:
        self.terrain = terrain
        self.geometry = geometry or RoverGeometry()
        self.limits = limits or DriveLimits()
        self.slip_model = slip_model or SlipModel()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.slip_noise = slip_noise
        self.wheel_xy = self.geometry.wheel_positions()
        self._plane_fit = plane_fit_matrix(self.wheel_xy)
        self.state = RoverState(x=x, y=y, yaw=wrap_angle(yaw))
        self.wheel_angles = np.zeros(len(WHEELS))
        self.wheel_rates = np.zeros(len(WHEELS))
        self.steering = np.zeros(len(WHEELS))
        self.stalled = np.zeros(len(WHEELS), dtype=bool)
        self.tilt_offset = (0.0, 0.0)
        self.collisions: list[Collision] = []
        self.commands_rejected = 0
        self.distance_m = 0.0
        self._command = LocomotionCommand()
        self._command_t = -math.inf
        self._slip_noise_state = 0.0
        self._contacts: set[tuple[float, float]] = set()
        self._tall_rocks = np.zeros((0, 4))
        self._tall_revision = -1
        self._settle()

    # -- commands ----------------------------------------------------------------------------------

    def command(self, cmd: LocomotionCommand, t: float) -> bool:
        """Accept a locomotion command at time `t`; a malformed one (unknown mode, non-finite numbers) is
        refused as the locomotion controller would, and the previous command stays. Returns accepted."""
        values = (cmd.speed_m_s, cmd.curvature_1_m, cmd.turn_rate_rad_s)
        if cmd.mode not in ("drive", "point_turn", "stop") or not all(math.isfinite(v) for v in values):
            self.commands_rejected += 1
            return False
        self._command = cmd
        self._command_t = t
        return True

    @property
    def watchdog_tripped(self) -> bool:
        """True while the command watchdog holds the wheels: a command was taken once, and none for longer
        than `limits.command_timeout_s` since (before the first command there is nothing to watch)."""
        return (math.isfinite(self._command_t)
                and self.state.t - self._command_t > self.limits.command_timeout_s)

    @property
    def command_age_s(self) -> float:
        """Seconds since the last accepted command (inf before the first)."""
        return self.state.t - self._command_t

    def _targets(self) -> tuple[float, float]:
        """Target (speed, yaw rate) of the current command, within limits."""
        lim = self.limits
        cmd = self._command
        if cmd.mode == "stop":
            return 0.0, 0.0
        if cmd.mode == "point_turn":
            return 0.0, max(-lim.max_turn_rate_rad_s, min(lim.max_turn_rate_rad_s, cmd.turn_rate_rad_s))
        speed = max(-lim.max_speed_m_s, min(lim.max_speed_m_s, cmd.speed_m_s))
        rate = speed * cmd.curvature_1_m
        if abs(rate) > lim.max_turn_rate_rad_s:
            speed *= lim.max_turn_rate_rad_s / abs(rate)
            rate = math.copysign(lim.max_turn_rate_rad_s, rate)
        return speed, rate

    # -- stepping ----------------------------------------------------------------------------------

    def step(self, dt: float) -> Collision | None:
        """Advance by `dt` seconds; returns a new collision if a rock blocked the motion this step."""
        if not dt > 0:
            raise ValueError(f"Rover.step: dt must be > 0, got {dt}")
        st = self.state
        lim = self.limits
        if self.watchdog_tripped:
            self._watchdog_decelerate(dt)
        else:
            target_v, target_w = self._targets()
            st.wheel_speed_m_s = _approach(st.wheel_speed_m_s, target_v, lim.max_accel_m_s2 * dt)
            st.wheel_yaw_rate_rad_s = _approach(st.wheel_yaw_rate_rad_s, target_w, lim.max_yaw_accel_rad_s2 * dt)
        ground_speeds, self.steering = wheel_kinematics(self.wheel_xy, st.wheel_speed_m_s, st.wheel_yaw_rate_rad_s,
                                                        self.steering)
        self.wheel_rates = np.where(self.stalled, 0.0, ground_speeds / self.geometry.wheel_radius_m)
        self.wheel_angles = self.wheel_angles + self.wheel_rates * dt
        speed, lateral, yaw_rate = self._true_motion(dt, ground_speeds)
        yaw = wrap_angle(st.yaw + yaw_rate * dt)
        mid_yaw = st.yaw + 0.5 * yaw_rate * dt
        c, s = math.cos(mid_yaw), math.sin(mid_yaw)
        x = st.x + (speed * c - lateral * s) * dt
        y = st.y + (speed * s + lateral * c) * dt
        collision = self._check_rocks(x, y, yaw)
        if st.blocked:
            x, y, yaw = st.x, st.y, st.yaw
            speed = lateral = yaw_rate = 0.0
            st.slip = 1.0 if abs(st.wheel_speed_m_s) > 1e-9 else 0.0
        self.distance_m += math.hypot(x - st.x, y - st.y)
        st.speed_m_s, st.lateral_m_s, st.yaw_rate_rad_s = speed, lateral, yaw_rate
        self._move_to(x, y, yaw, dt)
        return collision

    def _watchdog_decelerate(self, dt: float) -> None:
        """Command watchdog: bring speed and turn rate to zero as fast as both acceleration limits allow,
        scaling them together so that their ratio, hence every wheel's steering angle, stays as it was."""
        st = self.state
        lim = self.limits
        v, w = abs(st.wheel_speed_m_s), abs(st.wheel_yaw_rate_rad_s)
        allowed = min(lim.max_accel_m_s2 * dt / v if v > 0 else math.inf,
                      lim.max_yaw_accel_rad_s2 * dt / w if w > 0 else math.inf)
        keep = max(0.0, 1.0 - allowed)
        st.wheel_speed_m_s *= keep
        st.wheel_yaw_rate_rad_s *= keep

    def _true_motion(self, dt: float, ground_speeds: FloatArray) -> tuple[float, float, float]:
        """True (forward speed, lateral speed, yaw rate) from the wheel motion, soil, slope and stalls."""
        st = self.state
        model = self.slip_model
        world = self._wheel_world_xy(st.x, st.y, st.yaw)
        soils = [int(code) for code in np.asarray(self.terrain.soil_at(world[:, 0], world[:, 1])).ravel().tolist()]
        st.soil = max(range(3), key=soils.count)
        direction = 1.0 if st.wheel_speed_m_s >= 0 else -1.0
        uphill = -st.terrain_pitch * direction
        slip, lateral_gain, sigma, base = model.mean_over_wheels(soils, uphill)
        decay = math.exp(-dt / model.noise_tau_s)
        if self.slip_noise:
            self._slip_noise_state = (self._slip_noise_state * decay
                                      + sigma * math.sqrt(1.0 - decay * decay) * float(self.rng.standard_normal()))
        n_stalled = int(self.stalled.sum())
        slip = min(1.0, max(-0.5, slip + self._slip_noise_state + model.stall_slip * n_stalled))
        point_turn = abs(st.wheel_speed_m_s) < 1e-6 and abs(st.wheel_yaw_rate_rad_s) > 0
        if point_turn:
            turn_slip = model.turn_slip_factor * base
            yaw_slip = min(1.0, max(0.0, turn_slip + self._slip_noise_state + model.stall_slip * n_stalled))
        else:
            yaw_slip = slip
        speed = st.wheel_speed_m_s * (1.0 - slip)
        yaw_rate = st.wheel_yaw_rate_rad_s * (1.0 - yaw_slip)
        if n_stalled and not point_turn:
            pull = float(np.sum(np.sign(self.wheel_xy[self.stalled, 1])))
            yaw_rate += pull * model.stall_yaw_gain * st.wheel_speed_m_s / self.geometry.track_m
        mean_wheel_speed = float(np.abs(ground_speeds).mean())
        lateral = -lateral_gain * mean_wheel_speed * math.tan(st.terrain_roll)
        st.slip = slip if abs(st.wheel_speed_m_s) > 1e-9 else (yaw_slip if point_turn else 0.0)
        return speed, lateral, yaw_rate

    def _wheel_world_xy(self, x: float, y: float, yaw: float) -> FloatArray:
        c, s = math.cos(yaw), math.sin(yaw)
        wx = self.wheel_xy[:, 0]
        wy = self.wheel_xy[:, 1]
        return np.column_stack([x + c * wx - s * wy, y + s * wx + c * wy])

    def _ground_plane(self, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        """(z, pitch, roll) of the plane through the six wheel contact heights."""
        world = self._wheel_world_xy(x, y, yaw)
        heights = np.asarray(self.terrain.height_at(world[:, 0], world[:, 1]), dtype=np.float64)
        a, b, c = self._plane_fit @ heights
        pitch, roll = attitude_from_plane(float(b), float(c))
        return float(a), pitch, roll

    def _settle(self) -> None:
        """Put the rover on the ground at its current (x, y, yaw) with no suspension lag."""
        st = self.state
        st.z, st.terrain_pitch, st.terrain_roll = self._ground_plane(st.x, st.y, st.yaw)
        st.pitch = st.terrain_pitch + self.tilt_offset[1]
        st.roll = st.terrain_roll + self.tilt_offset[0]
        self._R = self.rotation()

    def _move_to(self, x: float, y: float, yaw: float, dt: float) -> None:
        st = self.state
        old_position = np.array([st.x, st.y, st.z])
        old_velocity = st.velocity_world
        old_R = self._R
        z, pitch, roll = self._ground_plane(x, y, yaw)
        tau = self.limits.suspension_tau_s
        alpha = 1.0 if tau == 0 else 1.0 - math.exp(-dt / tau)
        st.x, st.y, st.yaw = x, y, yaw
        st.z += alpha * (z - st.z)
        st.terrain_pitch += alpha * (pitch - st.terrain_pitch)
        st.terrain_roll += alpha * (roll - st.terrain_roll)
        st.pitch = st.terrain_pitch + self.tilt_offset[1]
        st.roll = st.terrain_roll + self.tilt_offset[0]
        st.t += dt
        self._R = self.rotation()
        st.velocity_world = (np.array([st.x, st.y, st.z]) - old_position) / dt
        st.accel_world = (st.velocity_world - old_velocity) / dt
        st.omega_body = rotation_log(old_R.T @ self._R) / dt

    # -- rocks -------------------------------------------------------------------------------------

    def _tall_rock_array(self) -> FloatArray:
        if self._tall_revision != self.terrain.revision:
            rocks = self.terrain.rock_array()
            self._tall_rocks = rocks[rocks[:, 3] > self.limits.climb_height_m] if len(rocks) else np.zeros((0, 4))
            self._tall_revision = self.terrain.revision
        return self._tall_rocks

    def _check_rocks(self, x: float, y: float, yaw: float) -> Collision | None:
        """Block a move that pushes the footprint deeper into a rock too tall to climb."""
        st = self.state
        rocks = self._tall_rock_array()
        st.blocked = False
        if len(rocks) == 0:
            return None
        reach = math.hypot(*self.geometry.footprint_half_extents) + 0.5 * float(rocks[:, 2].max()) + 0.5
        near = rocks[np.hypot(rocks[:, 0] - st.x, rocks[:, 1] - st.y) < reach]
        if len(near) == 0:
            self._contacts.clear()
            return None
        half = self.geometry.footprint_half_extents
        now = footprint_penetration(near, st.x, st.y, st.yaw, half)
        after = footprint_penetration(near, x, y, yaw, half)
        pushing = (after > 0) & (after > now + 1e-9)
        for i in np.flatnonzero(now < -0.05):
            self._contacts.discard((float(near[i, 0]), float(near[i, 1])))
        if not pushing.any():
            return None
        st.blocked = True
        new: Collision | None = None
        for i in np.flatnonzero(pushing):
            key = (float(near[i, 0]), float(near[i, 1]))
            if key in self._contacts:
                continue
            self._contacts.add(key)
            new = Collision(st.t, key[0], key[1], float(near[i, 2]), float(near[i, 3]), st.x, st.y)
            self.collisions.append(new)
        return new

    # -- views -------------------------------------------------------------------------------------

    def rotation(self) -> FloatArray:
        """Body-to-world rotation of the true attitude."""
        st = self.state
        return rotation_world_from_body(st.yaw, st.pitch, st.roll)

    def position(self) -> FloatArray:
        """Body origin (on the ground under the rover centre) in world coordinates."""
        st = self.state
        return np.array([st.x, st.y, st.z])

    def specific_force_body(self) -> FloatArray:
        """What an ideal accelerometer measures: R^T (a - g), with g = (0, 0, -3.721) m/s^2."""
        gravity = np.array([0.0, 0.0, -MARS_GRAVITY_M_S2])
        return self._R.T @ (self.state.accel_world - gravity)

    def set_stalled(self, wheel: int, stalled: bool) -> None:
        """Motor stall fault: wheel `wheel` (index into WHEELS) stops turning and drags."""
        self.stalled[wheel] = stalled


def wheel_index(name: str) -> int:
    """Index of a wheel name (FL, FR, ML, MR, RL, RR); ValueError naming the choices otherwise."""
    upper = name.upper()
    if upper not in WHEELS:
        raise ValueError(f"unknown wheel {name!r} (wheels: {', '.join(WHEELS)})")
    return WHEELS.index(upper)


__all__ = [
    "MARS_GRAVITY_M_S2",
    "SOIL_NAMES",
    "Collision",
    "DriveLimits",
    "Rover",
    "RoverGeometry",
    "RoverState",
    "SlipModel",
    "SoilTraction",
    "TerrainQueries",
    "attitude_from_plane",
    "footprint_penetration",
    "plane_fit_matrix",
    "rotation_log",
    "wheel_index",
    "wheel_kinematics",
    "wrap_angle",
]

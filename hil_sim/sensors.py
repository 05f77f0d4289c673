"""Sensor models: what the rover's hardware reports about the true motion, with realistic errors.

- IMU (100 Hz): body-frame gyro and specific force (x forward, y left, z up; gravity 3.721 m/s^2), each
  with white noise, a constant bias drawn at power-on and a bias random walk, all from a seeded RNG;
- wheel encoders (50 Hz): cumulative angle (quantised to the encoder resolution) and angular speed of
  each wheel, following the *commanded* wheel motion (a slipping wheel still turns);
- steering angles (50 Hz) and motor status (10 Hz: currents from load, stall flags);
- cameras: stereo rigs (`hil_sim.camera.StereoRig`) rendered from the TRUE pose by `hil_sim.render`, as
  `fsw.msgs.sensors.Image` (mono8) with `CameraCalibration`, plus the ground-truth depth for tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fsw.msgs.foxglove import Time
from fsw.msgs.sensors import CameraCalibration, Image
from fsw.msgs.vehicle import ImuSample, MotorStatus, SteeringAngles, WheelEncoders
from hil_sim.camera import StereoRig
from hil_sim.render import Lighting, SensorNoise, render_rig
from hil_sim.rover import Rover
from hil_sim.terrain import Terrain

FloatArray = np.ndarray


@dataclass(frozen=True)
class ImuNoise:
    """IMU error model. White noise is the per-sample standard deviation at the sample rate; biases are
    drawn once (std given); random walks grow as std * sqrt(t)."""

    gyro_noise_rad_s: float = 0.0015
    gyro_bias_rad_s: float = 0.0005
    gyro_bias_walk_rad_s_per_sqrt_s: float = 2e-5
    accel_noise_m_s2: float = 0.01
    accel_bias_m_s2: float = 0.01
    accel_bias_walk_m_s2_per_sqrt_s: float = 1e-4

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (value >= 0 and math.isfinite(value)):
                raise ValueError(f"ImuNoise.{name} must be a finite number >= 0, got {value}")


class ImuModel:
    """Gyro and accelerometer with bias, bias random walk and white noise; `extra_*` add injected biases."""

    def __init__(self, noise: ImuNoise | None = None, rng: np.random.Generator | None = None) -> None:
        self.noise = noise or ImuNoise()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        n = self.noise
        self.gyro_bias = self.rng.normal(0.0, n.gyro_bias_rad_s, 3) if n.gyro_bias_rad_s else np.zeros(3)
        self.accel_bias = self.rng.normal(0.0, n.accel_bias_m_s2, 3) if n.accel_bias_m_s2 else np.zeros(3)
        self.extra_gyro_bias = np.zeros(3)
        self.extra_accel_bias = np.zeros(3)
        self.counter = 0

    def sample(self, omega_body: FloatArray, specific_force_body: FloatArray, dt: float) -> ImuSample:
        """One measurement of the true angular rate and specific force; the biases walk by `dt`."""
        n = self.noise
        rng = self.rng
        self.gyro_bias = self.gyro_bias + n.gyro_bias_walk_rad_s_per_sqrt_s * math.sqrt(dt) * rng.standard_normal(3)
        self.accel_bias = self.accel_bias + n.accel_bias_walk_m_s2_per_sqrt_s * math.sqrt(dt) * rng.standard_normal(3)
        gyro = omega_body + self.gyro_bias + self.extra_gyro_bias + n.gyro_noise_rad_s * rng.standard_normal(3)
        accel = (specific_force_body + self.accel_bias + self.extra_accel_bias
                 + n.accel_noise_m_s2 * rng.standard_normal(3))
        self.counter += 1
        return ImuSample(gyro=(float(gyro[0]), float(gyro[1]), float(gyro[2])),
                         accel=(float(accel[0]), float(accel[1]), float(accel[2])), counter=self.counter)


class EncoderModel:
    """Wheel encoders: the wheel angle quantised to `ticks_per_rev`; a stuck encoder repeats its last
    position and reports zero speed."""

    def __init__(self, ticks_per_rev: int = 4096) -> None:
        if ticks_per_rev < 1:
            raise ValueError(f"EncoderModel: ticks_per_rev must be >= 1, got {ticks_per_rev}")
        self.resolution_rad = 2.0 * math.pi / ticks_per_rev
        self._held: dict[int, float] = {}

    def read(self, wheel_angles: FloatArray, wheel_rates: FloatArray, stuck: set[int]) -> WheelEncoders:
        positions = np.round(np.asarray(wheel_angles) / self.resolution_rad) * self.resolution_rad
        speeds = np.asarray(wheel_rates, dtype=np.float64).copy()
        for wheel in list(self._held):
            if wheel not in stuck:
                del self._held[wheel]
        for wheel in stuck:
            held = self._held.setdefault(wheel, float(positions[wheel]))
            positions[wheel] = held
            speeds[wheel] = 0.0
        return WheelEncoders(positions_rad=[float(p) for p in positions], speeds_rad_s=[float(s) for s in speeds])


def steering_message(rover: Rover) -> SteeringAngles:
    return SteeringAngles(angles_rad=[float(a) for a in rover.steering])


@dataclass(frozen=True)
class MotorModel:
    """Drive motor currents (A): idle + load x (rolling resistance of the soil + grade + slip drag) when
    turning; a stalled motor that is commanded draws `stall_current_a`."""

    idle_current_a: float = 0.1
    load_current_a: float = 2.0
    rolling_resistance: tuple[float, float, float] = (0.05, 0.1, 0.2)
    stall_current_a: float = 3.5

    def read(self, rover: Rover) -> MotorStatus:
        st = rover.state
        grade = max(0.0, math.sin(-st.terrain_pitch * (1.0 if st.wheel_speed_m_s >= 0 else -1.0)))
        load = self.rolling_resistance[min(max(st.soil, 0), 2)] + grade + 0.3 * max(0.0, st.slip)
        commanded = abs(st.wheel_speed_m_s) > 1e-6 or abs(st.wheel_yaw_rate_rad_s) > 1e-6
        currents = []
        for stalled, rate in zip(rover.stalled, rover.wheel_rates, strict=True):
            if stalled and commanded:
                currents.append(self.stall_current_a)
            elif abs(rate) > 1e-6:
                currents.append(self.idle_current_a + self.load_current_a * load)
            else:
                currents.append(self.idle_current_a)
        return MotorStatus(currents_a=[round(c, 4) for c in currents], stalled=[bool(s) for s in rover.stalled])


@dataclass(frozen=True)
class StereoFrame:
    """One rendered stereo pair: uint8 images and float32 camera-frame depth (inf for sky)."""

    left: FloatArray
    right: FloatArray
    left_depth: FloatArray
    right_depth: FloatArray


class StereoCamera:
    """A stereo rig on the rover rendered from the true pose (shared exposure, independent noise)."""

    def __init__(self, rig: StereoRig, *, sun_direction: FloatArray, exposure: float = 1.0,
                 noise: SensorNoise | None = None, lighting: Lighting | None = None, shadows: bool = True,
                 rng: np.random.Generator | None = None) -> None:
        self.rig = rig
        self.sun_direction = np.asarray(sun_direction, dtype=np.float64)
        self.exposure = exposure
        self.noise = noise
        self.lighting = lighting
        self.shadows = shadows
        self.rng = rng
        self.frame_index = 0

    def capture(self, terrain: Terrain, R_world_from_body: FloatArray, body_position: FloatArray) -> StereoFrame:
        """Take the next frame: render it and count it (`frame_index`)."""
        self.frame_index += 1
        return self.render(terrain, R_world_from_body, body_position)

    def render(self, terrain: Terrain, R_world_from_body: FloatArray, body_position: FloatArray) -> StereoFrame:
        """The pair seen from a body pose, with this camera's noise stream (renders must come in capture
        order for the noise to be reproducible); counts nothing, so it may run on another thread."""
        result = render_rig(terrain, self.rig, R_world_from_body, body_position, self.sun_direction, self.exposure,
                            rng=self.rng, noise=self.noise, lighting=self.lighting, shadows=self.shadows,
                            output_dtype=np.uint8)
        return StereoFrame(result.left.image, result.right.image, result.left.depth, result.right.depth)

    def frame_id(self, side: str) -> str:
        return f"{self.rig.name}_{side}"

    def image(self, side: str, data: FloatArray, time_ns: int, frame_index: int) -> Image:
        """An Image message of one side's (possibly fault-modified) frame."""
        height, width = data.shape[:2]
        return Image(timestamp=Time.from_ns(time_ns), frame_id=self.frame_id(side), camera=self.frame_id(side),
                     width=width, height=height, encoding="mono8", data=np.ascontiguousarray(data),
                     frame_index=frame_index, exposure_s=0.005 * self.exposure)

    def depth_image(self, side: str, depth: FloatArray, time_ns: int, frame_index: int) -> Image:
        """Ground-truth depth as a 32FC1 Image (metres along the optical axis, inf for sky)."""
        height, width = depth.shape
        return Image(timestamp=Time.from_ns(time_ns), frame_id=self.frame_id(side), camera=self.frame_id(side),
                     width=width, height=height, encoding="32FC1",
                     data=np.ascontiguousarray(depth, dtype=np.float32), frame_index=frame_index)

    def calibration(self, side: str, time_ns: int) -> CameraCalibration:
        """Rectified pinhole calibration; the right camera's P[3] = -fx * baseline (ROS convention)."""
        k = self.rig.intrinsics
        tx = -k.fx * self.rig.baseline_m if side == "right" else 0.0
        return CameraCalibration(timestamp=Time.from_ns(time_ns), frame_id=self.frame_id(side), width=k.width,
                                 height=k.height, D=[0.0, 0.0, 0.0, 0.0, 0.0],
                                 K=[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
                                 P=[k.fx, 0.0, k.cx, tx, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0])


__all__ = [
    "EncoderModel",
    "ImuModel",
    "ImuNoise",
    "MotorModel",
    "StereoCamera",
    "StereoFrame",
    "steering_message",
]

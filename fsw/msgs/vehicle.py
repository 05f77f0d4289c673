"""Vehicle messages: what the rover's hardware (or hil_sim) and the CAN gateway exchange with the flight
software. They mirror the DBC frames (`bus/can/rover.dbc`) in engineering units.

Wheel order everywhere: front-left, front-right, middle-left, middle-right, rear-left, rear-right.
"""

from __future__ import annotations

from fsw.messages import Message

WHEELS = ("FL", "FR", "ML", "MR", "RL", "RR")


class WheelEncoders(Message, frozen=True, kw_only=True):
    """Wheel rotation from the motor encoders (50 Hz): cumulative angle and angular speed per wheel."""

    positions_rad: list[float]
    speeds_rad_s: list[float]


class SteeringAngles(Message, frozen=True, kw_only=True):
    """Steering angle of each of the six steerable wheels (50 Hz), positive = wheel turned left."""

    angles_rad: list[float]


class ImuSample(Message, frozen=True, kw_only=True):
    """Body-frame IMU sample (100 Hz): gyro rad/s and specific force m/s^2 (x forward, y left, z up)."""

    gyro: tuple[float, float, float]
    accel: tuple[float, float, float]
    counter: int = 0


class MotorStatus(Message, frozen=True, kw_only=True):
    """Drive motor currents and stall flags (10 Hz)."""

    currents_a: list[float]
    stalled: list[bool]


class LocomotionCommand(Message, frozen=True, kw_only=True):
    """What guidance asks the locomotion system to do.

    mode: `drive` (Ackermann: forward speed and path curvature), `point_turn` (turn in place at
    `turn_rate_rad_s`), `stop`.
    """

    mode: str = "stop"
    speed_m_s: float = 0.0
    curvature_1_m: float = 0.0
    turn_rate_rad_s: float = 0.0
    command_id: int = 0


class CanFrame(Message, frozen=True, kw_only=True):
    """A raw CAN frame as it crossed the wire (logged for re-simulation and diagnosis)."""

    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    direction: str = "rx"
    channel: str = ""

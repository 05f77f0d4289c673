"""Typed vehicle messages (`fsw.msgs.vehicle`) to and from lists of CAN frames of `rover.dbc`.

`VehicleCanCodec` keeps the state both directions need: rolling counters on transmit; on receive, a
`SampleAssembler` that joins the pages of multi-frame samples only when they share one counter (a lost
page drops that sample instead of mixing two), a repeated-frame check, and the unwrapping of the 24-bit
wheel angles into cumulative ones.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can

from bus.can.frames import (
    NODE_FSW,
    NODE_HARDWARE,
    CanDecodeError,
    CanEncodeError,
    DecodedFrame,
    FrameLayout,
    RejectReason,
    decode_frame,
    encode_frame,
    layout_by_name,
    layouts,
)
from fsw.msgs.vehicle import (
    WHEELS,
    ImuSample,
    LocomotionCommand,
    MotorStatus,
    SteeringAngles,
    WheelEncoders,
)

VehicleMessage = WheelEncoders | SteeringAngles | ImuSample | MotorStatus | LocomotionCommand

HEARTBEAT_FRAMES = {NODE_HARDWARE: "HW_HEARTBEAT", NODE_FSW: "FSW_HEARTBEAT"}
AXES = ("X", "Y", "Z")

# DBC signal names per wheel / axis, in message order (built once: the codec runs for every frame).
WHEEL_POS = tuple(f"WheelPos_{w}" for w in WHEELS)
WHEEL_SPD = tuple(f"WheelSpd_{w}" for w in WHEELS)
STEER_ANGLE = tuple(f"SteerAngle_{w}" for w in WHEELS)
MOTOR_CURRENT = tuple(f"MotorCurrent_{w}" for w in WHEELS)
MOTOR_STALL = tuple(f"MotorStall_{w}" for w in WHEELS)
IMU_GYRO = tuple(f"ImuGyro_{a}" for a in AXES)
IMU_ACCEL = tuple(f"ImuAccel_{a}" for a in AXES)
_POSITION_FIELDS = tuple(f"WheelEncoders.positions_rad[{w}]" for w in WHEELS)


@dataclass(frozen=True)
class Heartbeat:
    """A node's heartbeat as received: who sent it, the state it reports, its rolling counter."""

    node: str
    state: str
    counter: int


@dataclass(frozen=True)
class AssembledSample:
    """Every payload signal of one sample of a (possibly multi-page) frame, with its counter."""

    layout: FrameLayout
    counter: int
    signals: dict[str, float]


@dataclass
class _Pending:
    counter: int
    first_ns: int
    signals: dict[str, float] = field(default_factory=dict)
    pages: set[int] = field(default_factory=set)


class SampleAssembler:
    """Joins the pages of multi-page samples, keyed by the rolling counter.

    A page with another counter than the pending sample's, a page seen twice, or a sample older than
    `max_span_ns` abandons the pending sample (counted in `incomplete`): pages are never mixed.
    """

    def __init__(self, max_span_ns: int = 100_000_000) -> None:
        self.max_span_ns = max_span_ns
        self.incomplete = 0
        self._pending: dict[str, _Pending] = {}

    def add(self, frame: DecodedFrame, now_ns: int) -> AssembledSample | None:
        """The complete sample this frame finishes, or None while pages are missing."""
        layout = frame.layout
        if layout.page_count == 1:
            return AssembledSample(layout, frame.counter, frame.signals)
        pending = self._pending.get(layout.name)
        if pending is not None and (pending.counter != frame.counter or frame.page in pending.pages
                                    or now_ns - pending.first_ns > self.max_span_ns):
            self.incomplete += 1
            pending = None
        if pending is None:
            pending = _Pending(frame.counter, now_ns)
            self._pending[layout.name] = pending
        pending.signals.update(frame.signals)
        pending.pages.add(frame.page)
        if len(pending.pages) < layout.page_count:
            return None
        del self._pending[layout.name]
        return AssembledSample(layout, pending.counter, pending.signals)


class PositionUnwrapper:
    """Turns wrapped wheel angles (24-bit two's complement) into cumulative ones, per wheel.

    The first sample is taken as is (angles within +-838 rad pass unchanged); after that each wheel moves
    by the shortest wrapped difference, so the result stays cumulative across wraps.
    """

    def __init__(self, scale: float, bits: int) -> None:
        self.scale = scale
        self.modulus = 1 << bits
        self._counts: list[int] | None = None

    def wrap(self, position: float) -> float:
        """The value the wire carries for a cumulative `position` (rad)."""
        raw = round(position / self.scale) % self.modulus
        if raw >= self.modulus // 2:
            raw -= self.modulus
        return raw * self.scale

    def unwrap(self, wrapped: list[float]) -> list[float]:
        raws = [round(v / self.scale) for v in wrapped]
        if self._counts is None:
            self._counts = raws
        else:
            half = self.modulus // 2
            self._counts = [count + (raw - count + half) % self.modulus - half
                            for count, raw in zip(self._counts, raws, strict=True)]
        return [count * self.scale for count in self._counts]


def _six(values: list[float] | list[bool], what: str) -> list[Any]:
    if len(values) != len(WHEELS):
        raise CanEncodeError(f"{what} has {len(values)} entries, expected {len(WHEELS)} "
                             f"({', '.join(WHEELS)})")
    return list(values)


def _finite(value: float, what: str) -> float:
    if not math.isfinite(value):
        raise CanEncodeError(f"{what} = {value!r} is not finite")
    return float(value)


def _choice_number(layout: FrameLayout, signal: str, name: str, what: str) -> int:
    for number, label in layout.choices[signal].items():
        if label == name:
            return number
    allowed = ", ".join(layout.choices[signal].values())
    raise CanEncodeError(f"{what} = {name!r} is not one of {allowed}")


def _choice_name(layout: FrameLayout, signal: str, value: float) -> str:
    label = layout.choices[signal].get(round(value))
    if label is None:
        raise CanDecodeError(layout.frame_id, layout.name, RejectReason.OUT_OF_RANGE,
                             f"{signal} = {value:g} has no name in the value table")
    return label


def _split_pages(layout: FrameLayout, signals: dict[str, float]) -> list[tuple[int, dict[str, float]]]:
    return [(page, {name: signals[name] for name in names}) for page, names in layout.pages.items()]


class VehicleCanCodec:
    """Encodes typed vehicle messages into frames and decodes frames back, with per-link state.

    One instance per direction and link: the transmit counters and the receive-side assembly, repeat
    check and angle unwrapping all belong to one stream of frames.
    """

    def __init__(self, *, max_sample_span_ns: int = 100_000_000) -> None:
        self.assembler = SampleAssembler(max_sample_span_ns)
        wheel = layout_by_name("WHEEL_ENC")
        pos_signal = wheel.message.get_signal_by_name("WheelPos_FL")
        self.unwrapper = PositionUnwrapper(wheel.ranges["WheelPos_FL"].scale, pos_signal.length)
        self._tx_counters: dict[str, int] = {}
        self._last_rx: dict[tuple[int, int], bytes] = {}
        self._encoders: dict[type, Callable[[Any], tuple[FrameLayout, dict[str, float], int | None]]] = {
            WheelEncoders: self._wheel_signals,
            SteeringAngles: self._steering_signals,
            ImuSample: self._imu_signals,
            MotorStatus: self._motor_signals,
            LocomotionCommand: self._locomotion_signals,
        }

    @property
    def incomplete_samples(self) -> int:
        """Multi-page samples abandoned because a page was lost or came from another sample."""
        return self.assembler.incomplete

    # -- transmit --------------------------------------------------------------------------------------

    def encode(self, msg: VehicleMessage, *, timestamp: float = 0.0) -> list[can.Message]:
        """The frames carrying `msg`, in page order; CanEncodeError (a ValueError) if it cannot be sent."""
        encoder = self._encoders.get(type(msg))
        if encoder is None:
            raise CanEncodeError(f"no CAN frame carries {type(msg).__name__}")
        try:
            layout, signals, counter = encoder(msg)
            if counter is None:
                counter = self._next_counter(layout.name)
            return [encode_frame(layout, page_signals, counter=counter, page=page, timestamp=timestamp)
                    for page, page_signals in _split_pages(layout, signals)]
        except (CanEncodeError, TypeError) as exc:  # TypeError: a field of the wrong type
            raise CanEncodeError(f"cannot encode {type(msg).__name__}: {exc}") from exc

    def encode_heartbeat(self, node: str, state: str, *, timestamp: float = 0.0) -> can.Message:
        """The heartbeat frame of `node` (ROVER_HW or FSW) reporting `state` (init/operational/...)."""
        name = HEARTBEAT_FRAMES.get(node)
        if name is None:
            raise CanEncodeError(f"no heartbeat frame for node {node!r} "
                                 f"(nodes: {', '.join(HEARTBEAT_FRAMES)})")
        layout = layout_by_name(name)
        state_signal = layout.pages[0][0]
        number = _choice_number(layout, state_signal, state, f"{name}.{state_signal}")
        return encode_frame(layout, {state_signal: number}, counter=self._next_counter(name),
                            timestamp=timestamp)

    def _next_counter(self, name: str) -> int:
        counter = self._tx_counters.get(name, 0)
        self._tx_counters[name] = (counter + 1) & 0xF
        return counter

    def _wheel_signals(self, msg: WheelEncoders) -> tuple[FrameLayout, dict[str, float], int | None]:
        positions = _six(msg.positions_rad, "WheelEncoders.positions_rad")
        speeds = _six(msg.speeds_rad_s, "WheelEncoders.speeds_rad_s")
        signals = {name: self.unwrapper.wrap(_finite(p, what))
                   for name, what, p in zip(WHEEL_POS, _POSITION_FIELDS, positions, strict=True)}
        signals.update(zip(WHEEL_SPD, speeds, strict=True))
        return layout_by_name("WHEEL_ENC"), signals, None

    def _steering_signals(self, msg: SteeringAngles) -> tuple[FrameLayout, dict[str, float], int | None]:
        angles = _six(msg.angles_rad, "SteeringAngles.angles_rad")
        signals = dict(zip(STEER_ANGLE, angles, strict=True))
        return layout_by_name("STEERING"), signals, None

    def _imu_signals(self, msg: ImuSample) -> tuple[FrameLayout, dict[str, float], int | None]:
        if len(msg.gyro) != 3 or len(msg.accel) != 3:
            raise CanEncodeError(f"ImuSample needs 3 gyro and 3 accel axes, got {len(msg.gyro)} and "
                                 f"{len(msg.accel)}")
        signals = dict(zip(IMU_GYRO, msg.gyro, strict=True))
        signals.update(zip(IMU_ACCEL, msg.accel, strict=True))
        return layout_by_name("IMU"), signals, msg.counter & 0xF

    def _motor_signals(self, msg: MotorStatus) -> tuple[FrameLayout, dict[str, float], int | None]:
        currents = _six(msg.currents_a, "MotorStatus.currents_a")
        stalled = _six(msg.stalled, "MotorStatus.stalled")
        signals: dict[str, float] = dict(zip(MOTOR_CURRENT, currents, strict=True))
        signals.update((name, int(bool(s))) for name, s in zip(MOTOR_STALL, stalled, strict=True))
        return layout_by_name("MOTOR_STATUS"), signals, None

    def _locomotion_signals(self, msg: LocomotionCommand) -> tuple[FrameLayout, dict[str, float], int | None]:
        layout = layout_by_name("LOCO_CMD")
        mode = _choice_number(layout, "Loco_Mode", msg.mode, "LocomotionCommand.mode")
        signals = {"Loco_Mode": mode, "Loco_CommandId": msg.command_id & 0xFF, "Loco_Speed": msg.speed_m_s,
                   "Loco_Curvature": msg.curvature_1_m, "Loco_TurnRate": msg.turn_rate_rad_s}
        return layout, signals, None

    # -- receive ---------------------------------------------------------------------------------------

    def decode(self, frame: can.Message, now_ns: int = 0) -> VehicleMessage | Heartbeat | None:
        """The typed message this frame completes (None while a multi-page sample is incomplete).

        Raises CanDecodeError for a frame that is malformed, unknown, out of range or a repeat of the
        previous frame of its id and page (a counter that did not advance: stale or duplicated).
        """
        decoded = decode_frame(frame)
        key = (decoded.layout.frame_id, decoded.page)
        if self._last_rx.get(key) == decoded.data:
            raise CanDecodeError(decoded.layout.frame_id, decoded.layout.name, RejectReason.BAD_COUNTER,
                                 f"repeated frame: counter {decoded.counter} did not advance on page "
                                 f"{decoded.page} (stale or duplicated)")
        self._last_rx[key] = decoded.data
        sample = self.assembler.add(decoded, now_ns)
        if sample is None:
            return None
        return self._typed(sample)

    def _typed(self, sample: AssembledSample) -> VehicleMessage | Heartbeat:
        s = sample.signals
        name = sample.layout.name
        if name == "WHEEL_ENC":
            positions = self.unwrapper.unwrap([s[name] for name in WHEEL_POS])
            return WheelEncoders(positions_rad=positions, speeds_rad_s=[s[name] for name in WHEEL_SPD])
        if name == "STEERING":
            return SteeringAngles(angles_rad=[s[name] for name in STEER_ANGLE])
        if name == "IMU":
            gyro = (s["ImuGyro_X"], s["ImuGyro_Y"], s["ImuGyro_Z"])
            accel = (s["ImuAccel_X"], s["ImuAccel_Y"], s["ImuAccel_Z"])
            return ImuSample(gyro=gyro, accel=accel, counter=sample.counter)
        if name == "MOTOR_STATUS":
            return MotorStatus(currents_a=[s[name] for name in MOTOR_CURRENT],
                               stalled=[s[name] >= 0.5 for name in MOTOR_STALL])
        if name == "LOCO_CMD":
            return LocomotionCommand(mode=_choice_name(sample.layout, "Loco_Mode", s["Loco_Mode"]),
                                     speed_m_s=s["Loco_Speed"], curvature_1_m=s["Loco_Curvature"],
                                     turn_rate_rad_s=s["Loco_TurnRate"],
                                     command_id=round(s["Loco_CommandId"]))
        state_signal = sample.layout.pages[0][0]
        return Heartbeat(node=sample.layout.sender,
                         state=_choice_name(sample.layout, state_signal, s[state_signal]),
                         counter=sample.counter)


def sender_of(arbitration_id: int) -> str | None:
    """The DBC node that transmits frames with this id (None for ids the DBC does not define)."""
    layout = layouts().get(arbitration_id)
    return layout.sender if layout is not None else None

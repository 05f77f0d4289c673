"""Fault injection as data: a scenario's `[[faults]]` schedule (kind, start, end, target, params), checked
when the scenario is loaded and applied by the simulator through the sensors and the bus.

Every fault is announced on `/sim/faults` (`FaultStatus`) when it starts and when it ends, so the run
summary can match it with the flight software's detections. Kinds:

| kind | target | effect |
| --- | --- | --- |
| stereo_camera_failure | left / right / both | `mode`: `no_frames` (nothing published) or `black_frames` |
| frozen_camera | left / right / both | the last good frame is sent again and again |
| image_noise | left / right / both | additive Gaussian noise of `sigma_dn` grey levels |
| dust | left / right / both | contrast loss towards a bright haze (`opacity`) plus dark specks |
| imu_bias_step | - | `gyro_rad_s`, `accel_m_s2` added to the IMU biases |
| imu_dropout | - | no IMU samples |
| stuck_encoder | wheel (FL..RR) | the encoder repeats its last position, speed 0 |
| motor_stall | wheel (FL..RR) | the wheel stops turning and drags (slip, yaw pull), stall flag set |
| can_corruption | - | vehicle messages (`direction` rx, tx or both) get a flipped bit with probability `rate` |
| can_loss | - | vehicle messages are dropped with probability `rate` |
| bus_delay | - | sensor messages (`topics`: sensors, vehicle, cameras) are delayed by `delay_s` |
| bus_loss | - | sensor messages are dropped with probability `rate` |
| component_crash / component_hang / cpu_overload | flight component | a `ComponentFault` on the scheduler's test port |
| excessive_tilt | - | the rover's attitude is offset by `roll_deg`, `pitch_deg` (ramped over `ramp_s`) |
| obstacle_in_path | - | a rock appears `distance_m` ahead of the rover (`terrain.add_rock`) |

CAN faults: until a CAN gateway sits between simulator and flight software, the simulator corrupts and
drops the *typed* vehicle messages. With a gateway (simulator parameter `can_faults_at = "gateway"`) it only
announces them on `/sim/faults` and the gateway applies them to the frames.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

from fsw.messages import Message
from fsw.msgs.foxglove import Time
from fsw.msgs.mission import FaultStatus
from hil_sim.rover import wheel_index

FloatArray = np.ndarray

Rate = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
CameraName = Literal["navcam", "loccam"]


class _FaultParams(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Base of the per-kind parameter structs."""


class CameraFailureParams(_FaultParams, frozen=True, kw_only=True, forbid_unknown_fields=True):
    mode: Literal["no_frames", "black_frames"] = "no_frames"
    camera: CameraName = "navcam"


class CameraParams(_FaultParams, frozen=True, kw_only=True, forbid_unknown_fields=True):
    camera: CameraName = "navcam"


class ImageNoiseParams(_FaultParams, frozen=True, kw_only=True, forbid_unknown_fields=True):
    sigma_dn: Annotated[float, msgspec.Meta(gt=0.0, le=255.0)] = 25.0
    camera: CameraName = "navcam"


class DustParams(_FaultParams, frozen=True, kw_only=True, forbid_unknown_fields=True):
    opacity: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.6
    speck_fraction: Rate = 0.01
    camera: CameraName = "navcam"


class ImuBiasParams(_FaultParams, frozen=True, kw_only=True, forbid_unknown_fields=True):
    gyro_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.02)
    accel_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)


class NoFaultParams(_FaultParams, frozen=True, kw_only=True, forbid_unknown_fields=True):
    pass


class CanParams(_FaultParams, frozen=True, kw_only=True, forbid_unknown_fields=True):
    rate: Rate = 0.5
    direction: Literal["rx", "tx", "both"] = "both"


class BusDelayParams(_FaultParams, frozen=True, kw_only=True, forbid_unknown_fields=True):
    delay_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.5
    topics: Literal["sensors", "vehicle", "cameras"] = "sensors"


class BusLossParams(_FaultParams, frozen=True, kw_only=True, forbid_unknown_fields=True):
    rate: Rate = 0.5
    topics: Literal["sensors", "vehicle", "cameras"] = "sensors"


class CpuOverloadParams(_FaultParams, frozen=True, kw_only=True, forbid_unknown_fields=True):
    factor: Annotated[float, msgspec.Meta(gt=1.0, le=100.0)] = 3.0


class TiltParams(_FaultParams, frozen=True, kw_only=True, forbid_unknown_fields=True):
    roll_deg: Annotated[float, msgspec.Meta(ge=-60.0, le=60.0)] = 0.0
    pitch_deg: Annotated[float, msgspec.Meta(ge=-60.0, le=60.0)] = -35.0
    ramp_s: Annotated[float, msgspec.Meta(ge=0.0, le=60.0)] = 1.0


class ObstacleParams(_FaultParams, frozen=True, kw_only=True, forbid_unknown_fields=True):
    distance_m: Annotated[float, msgspec.Meta(gt=0.5, le=50.0)] = 3.0
    lateral_m: Annotated[float, msgspec.Meta(ge=-20.0, le=20.0)] = 0.0
    diameter_m: Annotated[float, msgspec.Meta(gt=0.05, le=5.0)] = 0.6
    height_m: Annotated[float, msgspec.Meta(gt=0.02, le=3.0)] = 0.4


TargetRule = Literal["camera_side", "wheel", "component", "none"]

FAULT_KINDS: dict[str, tuple[type[_FaultParams], TargetRule]] = {
    "stereo_camera_failure": (CameraFailureParams, "camera_side"),
    "frozen_camera": (CameraParams, "camera_side"),
    "image_noise": (ImageNoiseParams, "camera_side"),
    "dust": (DustParams, "camera_side"),
    "imu_bias_step": (ImuBiasParams, "none"),
    "imu_dropout": (NoFaultParams, "none"),
    "stuck_encoder": (NoFaultParams, "wheel"),
    "motor_stall": (NoFaultParams, "wheel"),
    "can_corruption": (CanParams, "none"),
    "can_loss": (CanParams, "none"),
    "bus_delay": (BusDelayParams, "none"),
    "bus_loss": (BusLossParams, "none"),
    "component_crash": (NoFaultParams, "component"),
    "component_hang": (NoFaultParams, "component"),
    "cpu_overload": (CpuOverloadParams, "component"),
    "excessive_tilt": (TiltParams, "none"),
    "obstacle_in_path": (ObstacleParams, "none"),
}

# ComponentFault kinds understood by the scheduler's test port.
COMPONENT_FAULT_KIND = {"component_crash": "crash", "component_hang": "hang", "cpu_overload": "slow"}


class FaultEntry(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One `[[faults]]` entry as written in a scenario file."""

    kind: str
    start_s: Annotated[float, msgspec.Meta(ge=0.0)]
    end_s: Annotated[float, msgspec.Meta(ge=0.0)] | None = None
    target: str = ""
    params: dict[str, Any] = {}
    id: str = ""


@dataclass(frozen=True)
class Fault:
    """A checked fault: its id, kind, timing, target and typed parameters."""

    id: str
    kind: str
    start_s: float
    end_s: float | None
    target: str
    params: _FaultParams

    def status(self, active: bool, time_ns: int) -> FaultStatus:
        return FaultStatus(timestamp=Time.from_ns(time_ns), fault_id=self.id, kind=self.kind, target=self.target,
                           active=active, start_s=self.start_s, end_s=self.end_s,
                           params=msgspec.to_builtins(self.params))


def located_message(exc: msgspec.ValidationError, prefix: str = "") -> str:
    """msgspec's "reason - at `$.a.b[0]`" as "prefix.a.b[0]: reason" (the key first, then why)."""
    text = str(exc)
    reason, sep, where = text.rpartition(" - at `")
    key = where.rstrip("`").removeprefix("$").lstrip(".") if sep else ""
    if not sep:
        reason = text
    path = ".".join(p for p in (prefix, key) if p).replace(".[", "[")
    return f"{path}: {reason}" if path else reason


def check_fault(entry: FaultEntry, index: int) -> Fault:
    """Validate one entry; ValueError naming `faults[index].<key>` and the reason."""
    where = f"faults[{index}]"
    spec = FAULT_KINDS.get(entry.kind)
    if spec is None:
        raise ValueError(f"{where}.kind: unknown fault kind {entry.kind!r} (kinds: {', '.join(FAULT_KINDS)})")
    params_type, rule = spec
    if entry.end_s is not None and entry.end_s <= entry.start_s:
        raise ValueError(f"{where}.end_s: must be after start_s ({entry.end_s} <= {entry.start_s})")
    try:
        params = msgspec.convert(entry.params, params_type)
    except msgspec.ValidationError as exc:
        raise ValueError(located_message(exc, f"{where}.params")) from exc
    target = entry.target
    if rule == "camera_side":
        target = target or "both"
        if target not in ("left", "right", "both"):
            raise ValueError(f"{where}.target: {entry.kind} needs left, right or both, got {target!r}")
    elif rule == "wheel":
        try:
            wheel_index(target)
        except ValueError as exc:
            raise ValueError(f"{where}.target: {exc}") from exc
        target = target.upper()
    elif rule == "component" and not target.isidentifier():
        raise ValueError(f"{where}.target: {entry.kind} needs the name of a flight component, got {target!r}")
    if isinstance(params, TiltParams) and params.roll_deg == 0 and params.pitch_deg == 0:
        raise ValueError(f"{where}.params: excessive_tilt needs a non-zero roll_deg or pitch_deg")
    return Fault(entry.id or f"{entry.kind}-{index}", entry.kind, entry.start_s, entry.end_s, target, params)


def check_faults(entries: list[FaultEntry]) -> list[Fault]:
    faults = [check_fault(e, i) for i, e in enumerate(entries)]
    seen: set[str] = set()
    for i, f in enumerate(faults):
        if f.id in seen:
            raise ValueError(f"faults[{i}].id: fault id {f.id!r} is used twice")
        seen.add(f.id)
    return faults


class FaultInjector:
    """The schedule at run time: which faults start or end now, which are active, and their effects."""

    def __init__(self, faults: list[Fault]) -> None:
        self.faults = sorted(faults, key=lambda f: (f.start_s, f.id))
        self.active: dict[str, Fault] = {}
        self._started: set[str] = set()

    def update(self, t: float) -> tuple[list[Fault], list[Fault]]:
        """Faults that start and that end at time `t` (seconds); updates the active set."""
        started = [f for f in self.faults if f.id not in self._started and t >= f.start_s - 1e-9]
        for f in started:
            self._started.add(f.id)
            self.active[f.id] = f
        ended = [f for f in list(self.active.values()) if f.end_s is not None and t >= f.end_s - 1e-9]
        for f in ended:
            del self.active[f.id]
        return started, ended

    def of_kind(self, *kinds: str) -> list[Fault]:
        return [f for f in self.active.values() if f.kind in kinds]

    # -- effects -----------------------------------------------------------------------------------

    def camera_faults(self, camera: str, side: str) -> list[Fault]:
        """Active image faults for one camera side, in the order they apply."""
        order = ("dust", "image_noise", "frozen_camera", "stereo_camera_failure")
        hits = [f for f in self.active.values() if f.kind in order and f.target in (side, "both")
                and getattr(f.params, "camera", "navcam") == camera]
        return sorted(hits, key=lambda f: order.index(f.kind))

    def camera_silent(self, camera: str, side: str) -> bool:
        """True when this camera side publishes nothing (no_frames)."""
        return any(isinstance(f.params, CameraFailureParams) and f.params.mode == "no_frames"
                   for f in self.camera_faults(camera, side))

    def imu_dropout(self) -> bool:
        return bool(self.of_kind("imu_dropout"))

    def imu_extra_bias(self) -> tuple[FloatArray, FloatArray]:
        gyro = np.zeros(3)
        accel = np.zeros(3)
        for f in self.of_kind("imu_bias_step"):
            assert isinstance(f.params, ImuBiasParams)
            gyro += np.array(f.params.gyro_rad_s)
            accel += np.array(f.params.accel_m_s2)
        return gyro, accel

    def wheels(self, kind: str) -> set[int]:
        return {wheel_index(f.target) for f in self.of_kind(kind)}

    def tilt_offset(self, t: float) -> tuple[float, float]:
        """(roll, pitch) offset in radians, ramped in over `ramp_s` after the fault starts."""
        roll = pitch = 0.0
        for f in self.of_kind("excessive_tilt"):
            assert isinstance(f.params, TiltParams)
            ramp = f.params.ramp_s
            scale = 1.0 if ramp == 0 else min(1.0, max(0.0, (t - f.start_s) / ramp))
            roll += scale * math.radians(f.params.roll_deg)
            pitch += scale * math.radians(f.params.pitch_deg)
        return roll, pitch

    def loss_rate(self, category: str, *, include_can: bool = True) -> float:
        """Probability that a message of `category` (vehicle_rx, vehicle_tx, cameras) is dropped; CAN loss
        is left out when a gateway applies it to the frames."""
        keep = 1.0
        kinds = ("bus_loss", "can_loss") if include_can else ("bus_loss",)
        for f in self.of_kind(*kinds):
            if _applies(f, category):
                keep *= 1.0 - float(getattr(f.params, "rate", 0.0))
        return 1.0 - keep

    def corruption_rate(self, category: str) -> float:
        keep = 1.0
        for f in self.of_kind("can_corruption"):
            if _applies(f, category):
                keep *= 1.0 - float(getattr(f.params, "rate", 0.0))
        return 1.0 - keep

    def delay_s(self, category: str) -> float:
        return max((f.params.delay_s for f in self.of_kind("bus_delay")
                    if isinstance(f.params, BusDelayParams) and _applies(f, category)), default=0.0)


def _applies(fault: Fault, category: str) -> bool:
    params = fault.params
    if isinstance(params, CanParams):
        wanted = {"rx": {"vehicle_rx"}, "tx": {"vehicle_tx"}, "both": {"vehicle_rx", "vehicle_tx"}}[params.direction]
        return category in wanted
    if isinstance(params, (BusDelayParams, BusLossParams)):
        wanted = {"sensors": {"vehicle_rx", "cameras"}, "vehicle": {"vehicle_rx"},
                  "cameras": {"cameras"}}[params.topics]
        return category in wanted
    return False


def apply_image_faults(image: FloatArray, faults: list[Fault], last_good: FloatArray | None,
                       rng: np.random.Generator) -> FloatArray | None:
    """The frame a faulty camera delivers (uint8), or None when it delivers nothing."""
    out = image
    for f in faults:
        p = f.params
        if isinstance(p, DustParams):
            haze = np.float32(200.0)
            hazy = out.astype(np.float32) * np.float32(1.0 - p.opacity) + haze * np.float32(p.opacity)
            specks = rng.random(out.shape) < p.speck_fraction
            hazy[specks] *= np.float32(0.3)
            out = np.clip(hazy, 0, 255).astype(np.uint8)
        elif isinstance(p, ImageNoiseParams):
            noisy = out.astype(np.float32) + rng.normal(0.0, p.sigma_dn, out.shape).astype(np.float32)
            out = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        elif f.kind == "frozen_camera":
            out = last_good if last_good is not None else out
        elif isinstance(p, CameraFailureParams):
            if p.mode == "no_frames":
                return None
            out = np.zeros_like(out)
    return out


def corrupt_message(msg: Message, rng: np.random.Generator) -> Message:
    """The message with one bit flipped in the sign, exponent or top of the mantissa of one of its float
    values (as a 32-bit float, the width of most CAN signals here): a corrupted frame that got through."""
    fields = [name for name in msg.__struct_fields__ if name not in ("header", "timestamp")]
    slots: list[tuple[str, int]] = []
    for name in fields:
        value = getattr(msg, name)
        if isinstance(value, float):
            slots.append((name, -1))
        elif isinstance(value, (list, tuple)) and value and isinstance(value[0], float):
            slots.extend((name, i) for i in range(len(value)))
    if not slots:
        return msg
    name, index = slots[int(rng.integers(len(slots)))]
    bit = int(rng.integers(16, 32))
    value = getattr(msg, name)
    if index < 0:
        return msgspec.structs.replace(msg, **{name: _flip_bit(value, bit)})
    items = list(value)
    items[index] = _flip_bit(items[index], bit)
    return msgspec.structs.replace(msg, **{name: type(value)(items)})


def _flip_bit(value: float, bit: int) -> float:
    (raw,) = struct.unpack("<I", struct.pack("<f", float(np.float32(value)) if math.isfinite(value) else value))
    (flipped,) = struct.unpack("<f", struct.pack("<I", raw ^ (1 << bit)))
    return float(flipped)


__all__ = [
    "COMPONENT_FAULT_KIND",
    "FAULT_KINDS",
    "Fault",
    "FaultEntry",
    "FaultInjector",
    "apply_image_faults",
    "check_fault",
    "check_faults",
    "corrupt_message",
    "located_message",
]

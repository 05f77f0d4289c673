"""`CanGateway`: a component that bridges a python-can bus and the framework bus.

Role `fsw` (the flight computer): sensor frames from ROVER_HW become typed `WheelEncoders`,
`SteeringAngles`, `ImuSample` and `MotorStatus` outputs; `LocomotionCommand` inputs go out as frames.
Role `hardware` (the simulator standing in for the locomotion electronics): the mirror image.
Both send a heartbeat, log every frame as `CanFrame` on `/can/rx` and `/can/tx`, count and report
malformed frames by reason, and flag send errors, bus-off and silence in `bus_ok` for FDIR.

Each step drains the CAN bus without blocking (`recv(timeout=0)`), so two gateways on the same
python-can virtual channel in one process exchange frames deterministically: frames sent by the one that
steps first are received by the other in the same tick, otherwise in the next. Stamps come from the
step's time, never from python-can's wall-clock timestamps.

In a single-process run the simulator's own sensor topics must differ from `/vehicle/*` (e.g.
`/sim/vehicle/*` into the hardware gateway), since the flight-side gateway publishes `/vehicle/*`.
"""

from __future__ import annotations

import functools
import importlib.resources
import ipaddress
import weakref
from collections import Counter, deque
from collections.abc import Callable
from typing import Annotated, Any, ClassVar, Literal

import can
import msgspec

from bus.can.codec import Heartbeat, VehicleCanCodec, VehicleMessage, sender_of
from bus.can.frames import DBC_RESOURCE, NODE_FSW, NODE_HARDWARE, CanDecodeError, CanEncodeError, RejectReason
from fsw.component import Component, Input, Output, Overflow, Telemetry
from fsw.context import StepContext
from fsw.msgs.core import Severity
from fsw.msgs.mission import FaultStatus
from fsw.msgs.vehicle import (
    CanFrame,
    ImuSample,
    LocomotionCommand,
    MotorStatus,
    SteeringAngles,
    WheelEncoders,
)
from fsw.params import RESTART_ONLY, Params

CAN_ERR_BUSOFF = 0x40
"""Bit of a SocketCAN error frame's id that says the controller went bus-off (linux/can/error.h)."""

ROLE_NODES = {"fsw": (NODE_FSW, NODE_HARDWARE), "hardware": (NODE_HARDWARE, NODE_FSW)}


WIRE_FAULTS = ("can_corruption", "can_loss")


def stuck_encoders(speeds_rad_s: list[float], *, moving_rad_s: float = 0.3, ratio: float = 0.2) -> int:
    """Encoders reading (almost) no motion while the median wheel turns: a stuck encoder or a seized
    wheel. Inner and outer wheels differ by the steering geometry, far less than this ratio."""
    magnitudes = sorted(abs(v) for v in speeds_rad_s)
    median = magnitudes[len(magnitudes) // 2]
    if median < moving_rad_s:
        return 0
    return sum(1 for v in magnitudes if v < ratio * median)


class CanGatewayParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    interface: Literal["virtual", "socketcan", "udp_multicast"] = "virtual"
    channel: str = "rover0"
    role: Annotated[Literal["fsw", "hardware"], RESTART_ONLY] = "fsw"
    """Restart-only: the role decides which ports the deployment wires and which frames are sent."""
    silence_timeout_s: Annotated[float, msgspec.Meta(gt=0.0, le=60.0)] = 0.5
    heartbeat_period_s: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.1
    udp_port: Annotated[int, msgspec.Meta(ge=1024, le=65535)] = 43113
    max_frames_per_step: Annotated[int, msgspec.Meta(ge=1, le=100_000)] = 1000
    max_sample_span_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.1
    log_frames: bool = True


class CanGateway(Component):
    """Bridges a python-can bus (virtual, SocketCAN or UDP multicast) and the framework bus.

    Rate group: the sensor rate (50-100 Hz), assigned by the deployment. Call `close()` when done with
    it (the python-can bus is also shut down when the gateway is garbage collected or at exit).
    """

    params_type = CanGatewayParams
    bus_wrapper: ClassVar[Callable[[can.BusABC, CanGatewayParams], can.BusABC] | None] = None
    """Wraps every python-can bus a gateway opens (None: used as opened). Process-wide; set only by
    `fsw node`, which counts and releases frames shared with another process in lock-step
    (fsw.lockstep.CanLedger)."""

    wheels_in = Input(WheelEncoders, required=False, depth=8, overflow=Overflow.KEEP_ALL,
                      doc="hardware role: encoder samples to send")
    steering_in = Input(SteeringAngles, required=False, depth=8, overflow=Overflow.KEEP_ALL,
                        doc="hardware role: steering samples to send")
    imu_in = Input(ImuSample, required=False, depth=32, overflow=Overflow.KEEP_ALL,
                   doc="hardware role: IMU samples to send")
    motors_in = Input(MotorStatus, required=False, depth=8, overflow=Overflow.KEEP_ALL,
                      doc="hardware role: motor status to send")
    locomotion_cmd_in = Input(LocomotionCommand, required=False, depth=8, overflow=Overflow.KEEP_ALL,
                              doc="fsw role: locomotion commands to send")

    wheels = Output(WheelEncoders, topic="/vehicle/wheels", doc="fsw role: decoded encoder samples")
    steering = Output(SteeringAngles, topic="/vehicle/steering", doc="fsw role: decoded steering angles")
    imu = Output(ImuSample, topic="/vehicle/imu", doc="fsw role: decoded IMU samples")
    motors = Output(MotorStatus, topic="/vehicle/motors", doc="fsw role: decoded motor status")
    locomotion_cmd = Output(LocomotionCommand, doc="hardware role: decoded locomotion commands")
    can_rx = Output(CanFrame, topic="/can/rx", doc="every frame received (rejected ones included)")
    can_tx = Output(CanFrame, topic="/can/tx", doc="every frame sent")

    rx_frames = Telemetry(int, doc="frames received from the peer (rejected ones included)")
    tx_frames = Telemetry(int, doc="frames sent")
    rejected = Telemetry(int, doc="received frames refused, all reasons")
    rejected_unknown_id = Telemetry(int, doc="refused: id not in the DBC")
    rejected_bad_length = Telemetry(int, doc="refused: DLC differs from the DBC")
    rejected_out_of_range = Telemetry(int, doc="refused: a signal outside its DBC range")
    rejected_bad_checksum = Telemetry(int, doc="refused: CRC mismatch (corrupted frame)")
    rejected_bad_mux = Telemetry(int, doc="refused: undefined multiplexer page")
    rejected_bad_counter = Telemetry(int, doc="refused: repeated frame, counter did not advance")
    rejected_unsupported = Telemetry(int, doc="refused: remote, FD or extended-id frame")
    incomplete_samples = Telemetry(int, doc="multi-frame samples dropped because a page was lost")
    rx_echoes = Telemetry(int, doc="own frames seen again (UDP multicast loops them back); ignored")
    error_frames = Telemetry(int, doc="CAN error frames reported by the controller")
    tx_errors = Telemetry(int, doc="sends that failed (CanError)")
    rx_errors = Telemetry(int, doc="receives that failed (CanError)")
    encode_refused = Telemetry(int, doc="input messages that could not be encoded (out of DBC range)")
    bus_ok = Telemetry(bool, doc="traffic from the peer within the timeout, sends succeed, not bus-off")
    silence_s = Telemetry(float, units="s", doc="time since the last valid frame from the peer")
    peer_state = Telemetry(str, doc="state the peer reports in its heartbeat (unknown before the first)")
    rx_age_s = Telemetry(float, units="s", doc="time since the last valid frame from the peer (FDIR: can_silent)")
    rejected_recent = Telemetry(int, doc="frames rejected in the last second (FDIR: corruption on the wire)")
    stalled_wheels = Telemetry(int, doc="fsw role: wheels whose motor reports a stall in the newest status")
    stuck_wheels = Telemetry(int, doc="fsw role: encoders reading no motion while the median wheel turns")
    wire_faults = Telemetry(int, doc="hardware role: frames corrupted or dropped by injected CAN faults")
    faults = Input(FaultStatus, required=False, depth=16, overflow=Overflow.KEEP_ALL,
                   doc="hardware role: /sim/faults; can_corruption / can_loss are applied to the frames on the wire")

    @classmethod
    def files_read(cls, params: Params) -> list[tuple[str, str, bytes]]:
        """The DBC this gateway codes frames with (a package resource)."""
        dbc = importlib.resources.files("bus.can").joinpath(DBC_RESOURCE)
        return [(f"dbc/{DBC_RESOURCE}", "text/x-dbc", dbc.read_bytes())]
    def __init__(self, name: str, params: Params) -> None:
        super().__init__(name, params)
        self._bus: can.BusABC | None = None
        self._finalizer: weakref.finalize[Any, Any] | None = None
        self._opened_with: tuple[str, str, int] | None = None
        self._codec = VehicleCanCodec()
        self._counts: Counter[str] = Counter()
        self._last_rx_ns = 0
        self._heard_peer = False
        self._last_heartbeat_ns: int | None = None
        self._silent = False
        self._tx_failing = False
        self._bus_off = False
        self._peer_state = "unknown"
        self._wire: dict[str, FaultStatus] = {}
        self._rejections: deque[int] = deque()
        self._stalled = 0
        self._stuck = 0

    # -- life cycle ------------------------------------------------------------------------------------

    def setup(self, ctx: StepContext) -> None:
        p = self._p(ctx)
        self.close()  # a second setup of the same instance must not leave a bus behind
        self._codec = VehicleCanCodec(max_sample_span_ns=round(p.max_sample_span_s * 1e9))
        self._last_rx_ns = ctx.time_ns
        self._attach(self._open(p), p)

    def on_params_changed(self, ctx: StepContext) -> None:
        """A new interface, channel or port opens its bus before the old one is shut, so a bus that cannot
        be opened raises (the change is refused) and the old one stays; the rest acts from the next step."""
        p = self._p(ctx)
        self._codec.assembler.max_span_ns = round(p.max_sample_span_s * 1e9)
        if self._bus is not None and self._opened_with != (p.interface, p.channel, p.udp_port):
            bus = self._open(p)
            self.close()
            self._attach(bus, p)

    def close(self) -> None:
        """Shut the python-can bus down (idempotent); the next `setup` opens a new one."""
        if self._finalizer is not None:
            self._finalizer()
        self._finalizer = None
        self._bus = None
        self._opened_with = None

    @property
    def can_bus(self) -> can.BusABC | None:
        """The python-can bus while open (for diagnosis and tests), else None."""
        return self._bus

    def fileno(self) -> int:
        """A file descriptor that becomes readable when frames arrive (-1 if the interface has none)."""
        if self._bus is None:
            return -1
        try:
            return self._bus.fileno()
        except NotImplementedError:
            return -1

    def _open(self, p: CanGatewayParams) -> can.BusABC:
        """A python-can bus on the parameters' interface and channel (wrapped by `bus_wrapper`)."""
        options: dict[str, Any] = {}
        if p.interface == "udp_multicast":
            try:
                multicast = ipaddress.ip_address(p.channel).is_multicast
            except ValueError:
                multicast = False
            if not multicast:
                raise ValueError(f"CAN gateway {self.name}: udp_multicast needs a multicast group address as "
                                 f"channel (e.g. 239.74.163.2), got {p.channel!r}")
            options = {"port": p.udp_port, "fd": False}
        try:
            bus = can.Bus(interface=p.interface, channel=p.channel, **options)
        except (can.CanError, OSError) as exc:
            raise can.CanInitializationError(
                f"CAN gateway {self.name}: cannot open {p.interface} channel {p.channel!r}: {exc}") from exc
        if CanGateway.bus_wrapper is not None:
            bus = CanGateway.bus_wrapper(bus, p)
        return bus

    def _attach(self, bus: can.BusABC, p: CanGatewayParams) -> None:
        self._bus = bus
        self._finalizer = weakref.finalize(self, bus.shutdown)
        self._opened_with = (p.interface, p.channel, p.udp_port)

    # -- step ------------------------------------------------------------------------------------------

    def step(self, ctx: StepContext) -> None:
        p = self._p(ctx)
        bus = self._bus
        if bus is None:
            raise RuntimeError(f"CAN gateway {self.name} was closed")
        self._take_wire_faults(ctx)
        self._receive(ctx, p, bus)
        self._transmit(ctx, p, bus)
        self._supervise(ctx, p)
        self._heartbeat(ctx, p, bus)
        self._report(ctx)

    @staticmethod
    def _p(ctx: StepContext) -> CanGatewayParams:
        p = ctx.params
        assert isinstance(p, CanGatewayParams)
        return p

    # -- receive ---------------------------------------------------------------------------------------

    def _receive(self, ctx: StepContext, p: CanGatewayParams, bus: can.BusABC) -> None:
        for _ in range(p.max_frames_per_step):
            try:
                frame = bus.recv(timeout=0.0)
            except can.CanError as exc:
                self._counts["rx_errors"] += 1
                ctx.event(Severity.WARNING_HI, "can_rx_error",
                          f"CAN receive failed on {p.interface} {p.channel}: {exc}", error=str(exc))
                return
            if frame is None:
                return
            self._on_frame(ctx, p, frame)

    def _take_wire_faults(self, ctx: StepContext) -> None:
        for status in ctx.new(self.faults):
            if status.kind not in WIRE_FAULTS:
                continue
            if status.active:
                self._wire[status.fault_id] = status
            else:
                self._wire.pop(status.fault_id, None)

    def _on_wire(self, ctx: StepContext, frame: can.Message, direction: str) -> can.Message | None:
        """Apply injected wire faults to a frame: drop it, or flip one bit (the receiver's CRC sees it).

        `direction` is seen from the flight software: rx = hardware to FSW, tx = FSW to hardware.
        """
        for status in self._wire.values():
            if status.params.get("direction", "both") not in (direction, "both"):
                continue
            if ctx.rng.random() >= float(status.params.get("rate", 1.0)):
                continue
            self._counts["wire_faults"] += 1
            if status.kind == "can_loss" or not frame.data:
                return None
            data = bytearray(frame.data)
            data[int(ctx.rng.integers(len(data)))] ^= 1 << int(ctx.rng.integers(8))
            frame = can.Message(arbitration_id=frame.arbitration_id, data=bytes(data),
                                is_extended_id=frame.is_extended_id, dlc=frame.dlc)
        return frame

    def _on_frame(self, ctx: StepContext, p: CanGatewayParams, frame: can.Message) -> None:
        own, peer = ROLE_NODES[p.role]
        if p.role == "hardware" and self._wire and not frame.is_error_frame:
            wired = self._on_wire(ctx, frame, "tx")
            if wired is None:
                return
            frame = wired
        if frame.is_error_frame:
            self._on_error_frame(ctx, p, frame)
            return
        if not frame.is_extended_id and sender_of(frame.arbitration_id) == own:
            self._counts["rx_echoes"] += 1
            return
        self._counts["rx_frames"] += 1
        self._log(ctx, p, self.can_rx, frame, "rx")
        try:
            result = self._codec.decode(frame, ctx.time_ns)
        except CanDecodeError as exc:
            self._reject(ctx, exc)
            return
        self._last_rx_ns = ctx.time_ns
        self._heard_peer = True
        self._bus_off = False
        if result is not None:
            self._deliver(ctx, peer, result)

    def _on_error_frame(self, ctx: StepContext, p: CanGatewayParams, frame: can.Message) -> None:
        self._counts["error_frames"] += 1
        self._log(ctx, p, self.can_rx, frame, "rx")
        if frame.arbitration_id & CAN_ERR_BUSOFF:
            if not self._bus_off:
                ctx.event(Severity.WARNING_HI, "can_bus_off",
                          f"CAN controller on {p.interface} {p.channel} went bus-off",
                          error_id=frame.arbitration_id)
            self._bus_off = True
        else:
            ctx.event(Severity.WARNING_LO, "can_error_frame",
                      f"CAN error frame 0x{frame.arbitration_id:08X} on {p.interface} {p.channel}",
                      error_id=frame.arbitration_id)

    def _reject(self, ctx: StepContext, exc: CanDecodeError) -> None:
        self._counts["rejected"] += 1
        self._counts[f"rejected_{exc.reason}"] += 1
        self._rejections.append(ctx.time_ns)
        ctx.event(Severity.WARNING_LO, f"can_rejected_{exc.reason}", str(exc),
                  frame_id=exc.arbitration_id, frame=exc.frame_name, reason=str(exc.reason))

    def _deliver(self, ctx: StepContext, peer: str, result: VehicleMessage | Heartbeat) -> None:
        if isinstance(result, Heartbeat):
            if result.node == peer and result.state != self._peer_state:
                bad = result.state in ("degraded", "fault")
                severity = Severity.WARNING_HI if bad else Severity.ACTIVITY_LO
                ctx.event(severity, "can_peer_state", f"{peer} reports state {result.state} "
                          f"(was {self._peer_state})", node=peer, state=result.state)
                self._peer_state = result.state
        elif isinstance(result, WheelEncoders):
            self._stuck = stuck_encoders(result.speeds_rad_s)
            ctx.emit(self.wheels, result)
        elif isinstance(result, SteeringAngles):
            ctx.emit(self.steering, result)
        elif isinstance(result, ImuSample):
            ctx.emit(self.imu, result)
        elif isinstance(result, MotorStatus):
            self._stalled = sum(1 for stalled in result.stalled if stalled)
            ctx.emit(self.motors, result)
        else:
            ctx.emit(self.locomotion_cmd, result)

    # -- transmit --------------------------------------------------------------------------------------

    def _transmit(self, ctx: StepContext, p: CanGatewayParams, bus: can.BusABC) -> None:
        sending = self._role_inputs(p.role)
        ports: tuple[Input[Any], ...] = (self.imu_in, self.wheels_in, self.steering_in, self.motors_in,
                                          self.locomotion_cmd_in)
        for port in ports:
            messages: list[Any] = ctx.new(port)
            if not messages:
                continue
            if port not in sending:
                ctx.event(Severity.WARNING_LO, "can_input_ignored",
                          f"{len(messages)} message(s) on {port.name} ignored: "
                          f"role {p.role} does not send them",
                          port=port.name, role=p.role)
                continue
            for msg in messages:
                try:
                    frames = self._codec.encode(msg, timestamp=ctx.t)
                except CanEncodeError as exc:
                    self._counts["encode_refused"] += 1
                    ctx.event(Severity.WARNING_LO, "can_encode_refused", str(exc), port=port.name)
                    continue
                for frame in frames:
                    self._send(ctx, p, bus, frame)

    def _role_inputs(self, role: str) -> tuple[Input[Any], ...]:
        if role == "fsw":
            return (self.locomotion_cmd_in,)
        return (self.imu_in, self.wheels_in, self.steering_in, self.motors_in)

    def _send(self, ctx: StepContext, p: CanGatewayParams, bus: can.BusABC, frame: can.Message) -> None:
        if p.role == "hardware" and self._wire:
            wired = self._on_wire(ctx, frame, "rx")
            if wired is None:
                return
            frame = wired
        try:
            bus.send(frame, timeout=0.0)
        except can.CanError as exc:
            self._counts["tx_errors"] += 1
            self._tx_failing = True
            ctx.event(Severity.WARNING_HI, "can_tx_error",
                      f"CAN send of 0x{frame.arbitration_id:03X} failed on {p.interface} {p.channel}: {exc}",
                      frame_id=frame.arbitration_id, error=str(exc))
            return
        self._tx_failing = False
        self._bus_off = False
        self._counts["tx_frames"] += 1
        self._log(ctx, p, self.can_tx, frame, "tx")

    def _heartbeat(self, ctx: StepContext, p: CanGatewayParams, bus: can.BusABC) -> None:
        if p.heartbeat_period_s <= 0.0:
            return
        period_ns = round(p.heartbeat_period_s * 1e9)
        if self._last_heartbeat_ns is not None and ctx.time_ns - self._last_heartbeat_ns < period_ns:
            return
        self._last_heartbeat_ns = ctx.time_ns
        state = "init" if not self._heard_peer else "operational" if self._is_ok() else "degraded"
        own, _ = ROLE_NODES[p.role]
        self._send(ctx, p, bus, self._codec.encode_heartbeat(own, state, timestamp=ctx.t))

    # -- supervision and telemetry ---------------------------------------------------------------------

    def _supervise(self, ctx: StepContext, p: CanGatewayParams) -> None:
        _, peer = ROLE_NODES[p.role]
        silence_s = (ctx.time_ns - self._last_rx_ns) * 1e-9
        silent = silence_s > p.silence_timeout_s
        if silent and not self._silent:
            ctx.event(Severity.WARNING_HI, "can_silence",
                      f"no valid CAN frame from {peer} on {p.interface} {p.channel} for {silence_s:.2f} s "
                      f"(timeout {p.silence_timeout_s} s)", node=peer, silence_s=silence_s)
        elif self._silent and not silent:
            ctx.event(Severity.ACTIVITY_HI, "can_traffic_resumed",
                      f"CAN traffic from {peer} on {p.interface} {p.channel} resumed", node=peer)
        self._silent = silent

    def _is_ok(self) -> bool:
        return not (self._silent or self._tx_failing or self._bus_off)

    def _report(self, ctx: StepContext) -> None:
        c = self._counts
        for channel in self._counted_channels():
            ctx.tlm(channel, c[channel.name])
        ctx.tlm(self.incomplete_samples, self._codec.incomplete_samples)
        ctx.tlm(self.bus_ok, self._is_ok())
        ctx.tlm(self.silence_s, round((ctx.time_ns - self._last_rx_ns) * 1e-9, 6))
        ctx.tlm(self.peer_state, self._peer_state)
        ctx.tlm(self.rx_age_s, round((ctx.time_ns - self._last_rx_ns) * 1e-9, 6))
        window_start = ctx.time_ns - 1_000_000_000
        while self._rejections and self._rejections[0] < window_start:
            self._rejections.popleft()
        ctx.tlm(self.rejected_recent, len(self._rejections))
        ctx.tlm(self.stalled_wheels, self._stalled)
        ctx.tlm(self.stuck_wheels, self._stuck)
        ctx.tlm(self.wire_faults, c["wire_faults"])

    @classmethod
    @functools.cache
    def _counted_channels(cls) -> tuple[Telemetry, ...]:
        """The telemetry channels that report a counter of `_counts` under their own name."""
        plain = (cls.rx_frames, cls.tx_frames, cls.rejected, cls.rx_echoes, cls.error_frames, cls.tx_errors,
                 cls.rx_errors, cls.encode_refused)
        return plain + tuple(getattr(cls, f"rejected_{reason}") for reason in RejectReason)

    def _log(self, ctx: StepContext, p: CanGatewayParams, port: Output[CanFrame], frame: can.Message,
             direction: str) -> None:
        if p.log_frames:
            ctx.emit(port, CanFrame(arbitration_id=frame.arbitration_id, data=bytes(frame.data),
                                    is_extended_id=frame.is_extended_id, direction=direction,
                                    channel=p.channel))

"""The simulated world as a framework component: terrain, rover, sensors and fault injector behind the bus.

The flight software sees only messages: vehicle data (`/vehicle/*`, typed messages mirroring the CAN
frames), camera frames (`/sim/navcam/...`), and takes `LocomotionCommand`s. Ground truth (`/truth/*`,
`/tf`), the mission status (`/sim/mission`) and fault announcements (`/sim/faults`) are for evaluation.

Seam for a CAN gateway: the vehicle outputs are ordinary output ports, so a deployment can remap them
(`outputs = { wheels = "/hw/vehicle/wheels", ... }`) to a gateway in the `hardware` role that frames them
onto `/can/rx`, and feed `cmd` from the gateway's decoded commands; with `can_faults_at = "gateway"` the
simulator leaves CAN corruption and loss to the gateway (it still announces them on `/sim/faults`).
Nothing here imports the gateway.

Motor command watchdog: the simulated motor controllers stop the wheels when locomotion commands stop
arriving for `motor_command_timeout_s` (the hardware's last line of defence, e.g. when the framework
stops stepping the components that command motion after a critical failure). The simulator says so:
a `motor_watchdog_tripped` event (and `motor_watchdog_cleared` when commands return) and the telemetry
channel `sim.motor_watchdog`.

Parameters are live: a `SET_PARAM` takes effect from the next step, except those marked `RESTART_ONLY`
(the world, its seed, the cameras' rigs, rates and noise streams, the IMU's noise, the camera latency,
and the initial scene's rock filter), which only change when the simulator is restarted.

Camera latency: with `camera_latency_s` > 0 a frame is rendered on a worker thread from the pose at its
capture while the flight software runs on (the renderer releases the GIL), and published that much later,
stamped with its capture time, as a real camera's readout and transfer delay. Runs stay reproducible:
the step that publishes a frame waits for it, frames render in capture order, and the terrain waits for
pending renders before it changes.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

from fsw.component import Component, Input, Output, Overflow, Telemetry
from fsw.context import StepContext
from fsw.messages import Message
from fsw.msgs.core import ComponentFault, Severity
from fsw.msgs.foxglove import FrameTransform, PoseInFrame, SceneUpdate, Time
from fsw.msgs.mission import FaultStatus, MissionStatus
from fsw.msgs.sensors import CameraCalibration, Image
from fsw.msgs.vehicle import ImuSample, LocomotionCommand, MotorStatus, SteeringAngles, WheelEncoders
from fsw.params import RESTART_ONLY, Params
from hil_sim import truth
from hil_sim.camera import hazcam_rig, navcam_rig
from hil_sim.faults import (
    COMPONENT_FAULT_KIND,
    CpuOverloadParams,
    Fault,
    FaultInjector,
    ObstacleParams,
    apply_image_faults,
    corrupt_message,
)
from hil_sim.render import sun_direction
from hil_sim.rover import SOIL_NAMES, DriveLimits, Rover
from hil_sim.scenario import Scenario, build_terrain, load
from hil_sim.sensors import EncoderModel, ImuModel, ImuNoise, MotorModel, StereoCamera, StereoFrame, steering_message
from hil_sim.terrain import Terrain

Hz = Annotated[float, msgspec.Meta(ge=0.0, le=100.0)]
Pixels = Annotated[int, msgspec.Meta(ge=16, le=2048)]
PositiveHz = Annotated[float, msgspec.Meta(gt=0.0, le=100.0)]

VEHICLE_RX = "vehicle_rx"
VEHICLE_TX = "vehicle_tx"
CAMERAS = "cameras"


class SimParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Simulator parameters. `scenario` is a shipped scenario name or a TOML path; `run_seed` gives the
    terrain seed when the scenario's world has none (the scheduler's seeded ctx.rng drives all noise);
    `camera_latency_s` is the delay from a frame's capture to its publication (0: the same step, rendered
    in line; > 0: rendered on a worker thread beside the flight software, see the module docstring);
    `motor_command_timeout_s` is the motor controllers' command watchdog: no locomotion command for
    longer and the wheels are stopped. Its default, 1 s, is ten periods of guidance's 10 Hz `ctrl` rate
    group (the deployments' rate for it) and the factory default of common motor drives' watchdogs.
    Every number is bounded and finite, so `fsw check` refuses what the simulator could not run."""

    scenario: Annotated[str, RESTART_ONLY] = "default"
    run_seed: Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1), RESTART_ONLY] = 0
    time_limit_s: Annotated[float, msgspec.Meta(gt=0.0, le=1e7)] | None = None
    navcam_rate_hz: Annotated[Hz, RESTART_ONLY] = 10.0
    navcam_width: Annotated[Pixels, RESTART_ONLY] = 256
    navcam_height: Annotated[Pixels, RESTART_ONLY] = 256
    loccam_rate_hz: Annotated[Hz, RESTART_ONLY] = 0.0
    loccam_width: Annotated[Pixels, RESTART_ONLY] = 256
    loccam_height: Annotated[Pixels, RESTART_ONLY] = 256
    calibration_rate_hz: PositiveHz = 1.0
    truth_rate_hz: PositiveHz = 50.0
    mission_rate_hz: PositiveHz = 1.0
    telemetry_rate_hz: PositiveHz = 10.0
    publish_depth: bool = False
    image_noise: Annotated[bool, RESTART_ONLY] = True
    imu_noise: Annotated[bool, RESTART_ONLY] = True
    slip_noise: bool = True
    shadows: bool = True
    exposure: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 1.0
    stop_at_goal: bool = True
    stuck_timeout_s: Annotated[float, msgspec.Meta(gt=0.0, le=3600.0)] = 10.0
    can_faults_at: Literal["sim", "gateway"] = "sim"
    scene_min_rock_height_m: Annotated[float, msgspec.Meta(ge=0.0, le=100.0), RESTART_ONLY] = 0.1
    camera_latency_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0), RESTART_ONLY] = 0.0
    motor_command_timeout_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 1.0


@dataclass(frozen=True)
class _PendingFrame:
    """A frame being rendered on the worker thread, due on the bus at `due_ns`."""

    due_ns: int
    camera: str
    index: int
    capture_ns: int
    frame: Future[StereoFrame]


def _period_ns(rate_hz: float) -> int:
    return round(1e9 / rate_hz) if rate_hz > 0 else 0


class _Every:
    """A periodic schedule on simulated time (deterministic: integer nanoseconds)."""

    def __init__(self, rate_hz: float) -> None:
        self.period_ns = _period_ns(rate_hz)
        self.next_ns = 0
        self.last_ns: int | None = None

    def due(self, time_ns: int) -> bool:
        if self.period_ns == 0 or time_ns < self.next_ns:
            return False
        self.last_ns = time_ns
        self.next_ns += self.period_ns * max(1, (time_ns - self.next_ns) // self.period_ns + 1)
        return True

    def set_rate(self, rate_hz: float) -> None:
        """A new rate (a live parameter change): the next time falls one new period after the last one."""
        period = _period_ns(rate_hz)
        if period == self.period_ns:
            return
        self.period_ns = period
        if self.last_ns is not None:
            self.next_ns = self.last_ns + period


class Simulator(Component):
    """Terrain, rover, sensors and faults of a scenario. Rate group: sim (100 Hz)."""

    rate_group = "sim"
    hardware = True
    params_type = SimParams

    cmd = Input(LocomotionCommand, required=False, depth=32, overflow=Overflow.KEEP_ALL,
                doc="locomotion commands from the flight software")

    wheels = Output(WheelEncoders, topic="/vehicle/wheels")
    steering = Output(SteeringAngles, topic="/vehicle/steering")
    imu = Output(ImuSample, topic="/vehicle/imu")
    motors = Output(MotorStatus, topic="/vehicle/motors")
    navcam_left = Output(Image, topic="/sim/navcam/left/image")
    navcam_right = Output(Image, topic="/sim/navcam/right/image")
    navcam_left_calibration = Output(CameraCalibration, topic="/sim/navcam/left/calibration")
    navcam_right_calibration = Output(CameraCalibration, topic="/sim/navcam/right/calibration")
    loccam_left = Output(Image, topic="/sim/loccam/left/image")
    loccam_right = Output(Image, topic="/sim/loccam/right/image")
    loccam_left_calibration = Output(CameraCalibration, topic="/sim/loccam/left/calibration")
    loccam_right_calibration = Output(CameraCalibration, topic="/sim/loccam/right/calibration")
    navcam_depth = Output(Image, topic="/truth/navcam/left/depth")
    truth_pose = Output(PoseInFrame, topic="/truth/pose")
    truth_slip = Output(truth.SlipTruth, topic="/truth/slip")
    truth_rocks = Output(SceneUpdate, topic="/truth/rocks")
    tf = Output(FrameTransform, topic="/tf")
    mission = Output(MissionStatus, topic="/sim/mission")
    faults = Output(FaultStatus, topic="/sim/faults")
    component_faults = Output(ComponentFault, topic="/sim/component_faults")

    x_m = Telemetry(float, units="m", doc="true x")
    y_m = Telemetry(float, units="m", doc="true y")
    yaw_deg = Telemetry(float, units="deg", doc="true heading, counter-clockwise from east")
    slip = Telemetry(float, doc="true longitudinal slip ratio")
    distance_m = Telemetry(float, units="m", doc="true distance travelled")
    goal_distance_m = Telemetry(float, units="m", doc="distance to the goal")
    collisions = Telemetry(int, doc="rock collisions so far")
    faults_active = Telemetry(int, doc="injected faults active now")
    messages_dropped = Telemetry(int, doc="sensor/vehicle messages dropped by injected faults")
    motor_watchdog = Telemetry(bool, doc="the motor controllers' command watchdog holds the wheels (no command "
                                         "for motor_command_timeout_s)")

    def __init__(self, name: str, params: Params) -> None:
        super().__init__(name, params)
        assert isinstance(params, SimParams)
        self.p = params
        self.scenario: Scenario = load(params.scenario)
        self.terrain: Terrain | None = None
        self.rover: Rover | None = None
        self.last_frame: StereoFrame | None = None
        self.outcome = ""
        self.finished = False
        self.dropped = 0
        self.corrupted = 0
        self._started = False
        self._pending: deque[_PendingFrame] = deque()
        self._render_pool: ThreadPoolExecutor | None = None
        self._watchdog_tripped = False

    # -- setup -------------------------------------------------------------------------------------

    def setup(self, ctx: StepContext) -> None:
        p = self.p = self._params(ctx)
        f = self.scenario.file
        streams = ctx.rng.spawn(7)
        self._rng_faults, self._rng_bus = streams[5], streams[6]
        self.terrain = build_terrain(self.scenario, p.run_seed)
        self.rover = Rover(self.terrain, x=f.start.x, y=f.start.y, yaw=math.radians(f.start.yaw_deg),
                           limits=DriveLimits(command_timeout_s=p.motor_command_timeout_s),
                           rng=streams[0], slip_noise=p.slip_noise)
        noise = ImuNoise() if p.imu_noise else ImuNoise(0, 0, 0, 0, 0, 0)
        self.imu_model = ImuModel(noise, streams[1])
        self.encoders = EncoderModel()
        self.motor_model = MotorModel()
        sun = sun_direction(f.world.sun.azimuth_deg, f.world.sun.elevation_deg)
        self.cameras: dict[str, StereoCamera] = {}
        self._camera_every: dict[str, _Every] = {}
        rigs = {"navcam": (navcam_rig(p.navcam_width, p.navcam_height), p.navcam_rate_hz, streams[2]),
                "loccam": (dataclasses.replace(hazcam_rig(p.loccam_width, p.loccam_height), name="loccam"),
                           p.loccam_rate_hz, streams[3])}
        for name, (rig, rate, rng) in rigs.items():
            if rate > 0:
                self.cameras[name] = StereoCamera(rig, sun_direction=sun, exposure=p.exposure, shadows=p.shadows,
                                                  rng=rng if p.image_noise else None)
                self._camera_every[name] = _Every(rate)
        self._last_image: dict[tuple[str, str], np.ndarray] = {}
        self._cancel_renders()
        self.injector = FaultInjector(self.scenario.faults)
        self._truth_every = _Every(p.truth_rate_hz)
        self._mission_every = _Every(p.mission_rate_hz)
        self._calibration_every = _Every(p.calibration_rate_hz)
        self._tlm_every = _Every(p.telemetry_rate_hz)
        self._encoder_every = _Every(50.0)
        self._motor_every = _Every(10.0)
        self._imu_every = _Every(100.0)
        self._delayed: list[tuple[int, int, Output[Any], Message]] = []
        self._delay_seq = 0
        self._progress: deque[tuple[float, float, float]] = deque()
        self._commanded_cum = 0.0
        self._true_cum = 0.0
        self._last_progress_t = -math.inf

    # -- parameters --------------------------------------------------------------------------------

    @staticmethod
    def _params(ctx: StepContext) -> SimParams:
        p = ctx.params
        assert isinstance(p, SimParams)
        return p

    def _take_params(self, ctx: StepContext, rover: Rover) -> None:
        """Live parameters: a changed set (SET_PARAM) reaches the models before this step runs. The
        restart-only ones (see SimParams) cannot change here: the framework refuses them."""
        p = self._params(ctx)
        if p is self.p:
            return
        self.p = p
        if rover.limits.command_timeout_s != p.motor_command_timeout_s:
            rover.limits = dataclasses.replace(rover.limits, command_timeout_s=p.motor_command_timeout_s)
        rover.slip_noise = p.slip_noise
        if any(c.exposure != p.exposure or c.shadows != p.shadows for c in self.cameras.values()):
            self._wait_for_renders()
            for camera in self.cameras.values():
                camera.exposure, camera.shadows = p.exposure, p.shadows
        self._truth_every.set_rate(p.truth_rate_hz)
        self._mission_every.set_rate(p.mission_rate_hz)
        self._calibration_every.set_rate(p.calibration_rate_hz)
        self._tlm_every.set_rate(p.telemetry_rate_hz)

    # -- step --------------------------------------------------------------------------------------

    def step(self, ctx: StepContext) -> None:
        rover, terrain = self.rover, self.terrain
        assert rover is not None and terrain is not None
        self._take_params(ctx, rover)
        first = not self._started
        if first:
            self._started = True
            ctx.emit(self.truth_rocks, self._initial_scene(ctx.time_ns))
        self._update_faults(ctx, rover, terrain)
        self._apply_fault_effects(ctx, rover)
        if not first:
            self._take_commands(ctx, rover)
            collision = rover.step(ctx.dt)
            if collision is not None:
                ctx.event(Severity.WARNING_HI, "rover_collision",
                          f"rover hit a {collision.rock_height:.2f} m rock at ({collision.rock_x:.2f}, "
                          f"{collision.rock_y:.2f})", **collision.to_dict())
            self._report_watchdog(ctx, rover)
        self._publish_sensors(ctx, rover, terrain)
        self._release_delayed(ctx)
        self._publish_truth(ctx, rover)
        self._judge_mission(ctx, rover)

    def _take_commands(self, ctx: StepContext, rover: Rover) -> None:
        for cmd in ctx.new(self.cmd):
            gated = self._gate(VEHICLE_TX, cmd)
            if isinstance(gated, LocomotionCommand):
                rover.command(gated, rover.state.t)

    def _report_watchdog(self, ctx: StepContext, rover: Rover) -> None:
        """Say when the motor controllers' command watchdog starts and stops holding the wheels."""
        tripped = rover.watchdog_tripped
        if tripped == self._watchdog_tripped:
            return
        self._watchdog_tripped = tripped
        timeout = rover.limits.command_timeout_s
        if tripped:
            ctx.event(Severity.WARNING_HI, "motor_watchdog_tripped",
                      f"motor controllers: no locomotion command for {rover.command_age_s:.2f} s (watchdog "
                      f"timeout {timeout:.2f} s): stopping the wheels, steering held",
                      timeout_s=timeout, speed_m_s=round(rover.state.wheel_speed_m_s, 4))
        else:
            ctx.event(Severity.ACTIVITY_HI, "motor_watchdog_cleared",
                      "motor controllers: locomotion commands arrive again; the watchdog releases the wheels",
                      timeout_s=timeout)

    def _apply_fault_effects(self, ctx: StepContext, rover: Rover) -> None:
        inj = self.injector
        stalled = inj.wheels("motor_stall")
        for i in range(len(rover.stalled)):
            rover.set_stalled(i, i in stalled)
        rover.tilt_offset = inj.tilt_offset(ctx.t)
        self.imu_model.extra_gyro_bias, self.imu_model.extra_accel_bias = inj.imu_extra_bias()

    # -- faults ------------------------------------------------------------------------------------

    def _update_faults(self, ctx: StepContext, rover: Rover, terrain: Terrain) -> None:
        started, ended = self.injector.update(ctx.t)
        for fault in started:
            ctx.emit(self.faults, fault.status(True, ctx.time_ns))
            ctx.event(Severity.ACTIVITY_HI, "fault_injected", f"fault {fault.id} ({fault.kind}) injected",
                      fault_id=fault.id, kind=fault.kind, target=fault.target)
            self._start_fault(ctx, fault, rover, terrain)
        for fault in ended:
            ctx.emit(self.faults, fault.status(False, ctx.time_ns))
            ctx.event(Severity.ACTIVITY_HI, "fault_cleared", f"fault {fault.id} ({fault.kind}) ended",
                      fault_id=fault.id, kind=fault.kind, target=fault.target)
            if fault.kind in COMPONENT_FAULT_KIND:
                ctx.emit(self.component_faults, ComponentFault(component=fault.target, kind="clear", active=False))

    def _start_fault(self, ctx: StepContext, fault: Fault, rover: Rover, terrain: Terrain) -> None:
        if fault.kind in COMPONENT_FAULT_KIND:
            factor = fault.params.factor if isinstance(fault.params, CpuOverloadParams) else 1.0
            ctx.emit(self.component_faults, ComponentFault(component=fault.target,
                                                           kind=COMPONENT_FAULT_KIND[fault.kind], factor=factor))
        elif isinstance(fault.params, ObstacleParams):
            self._place_obstacle(ctx, fault, fault.params, rover, terrain)

    def _place_obstacle(self, ctx: StepContext, fault: Fault, p: ObstacleParams, rover: Rover,
                        terrain: Terrain) -> None:
        st = rover.state
        c, s = math.cos(st.yaw), math.sin(st.yaw)
        x = st.x + p.distance_m * c - p.lateral_m * s
        y = st.y + p.distance_m * s + p.lateral_m * c
        if not terrain.contains(x, y):
            ctx.event(Severity.WARNING_LO, "obstacle_outside", f"fault {fault.id}: obstacle at ({x:.1f}, {y:.1f}) "
                      "would be off the terrain; not placed", fault_id=fault.id)
            return
        self._wait_for_renders()
        rock = terrain.add_rock(x, y, p.diameter_m, p.height_m, albedo=0.2)
        rows = np.array([[rock.x, rock.y, rock.diameter, rock.height]])
        ground = np.array([terrain.height_at(x, y) - rock.height])
        entity = truth.rock_scene(f"obstacle-{fault.id}", rows, ground, ctx.time_ns, color=truth.OBSTACLE_COLOR)
        ctx.emit(self.truth_rocks, truth.scene_update([entity]))

    def _gate(self, category: str, msg: Message) -> Message | None:
        """Bus faults on one message: dropped (None), corrupted, or as is. Delay is handled by `_send`."""
        inj = self.injector
        can_here = self.p.can_faults_at == "sim"
        loss = inj.loss_rate(category, include_can=can_here)
        if loss > 0 and self._rng_bus.random() < loss:
            self.dropped += 1
            return None
        corruption = inj.corruption_rate(category) if can_here else 0.0
        if corruption > 0 and self._rng_bus.random() < corruption:
            self.corrupted += 1
            return corrupt_message(msg, self._rng_bus)
        return msg

    def _send(self, ctx: StepContext, port: Output[Any], msg: Message, category: str) -> None:
        gated = self._gate(category, msg)
        if gated is None:
            return
        delay = self.injector.delay_s(category)
        if delay > 0:
            self._delay_seq += 1
            self._delayed.append((ctx.time_ns + round(delay * 1e9), self._delay_seq, port, gated))
            return
        ctx.emit(port, gated)

    def _release_delayed(self, ctx: StepContext) -> None:
        if not self._delayed:
            return
        due = sorted(d for d in self._delayed if d[0] <= ctx.time_ns)
        if not due:
            return
        self._delayed = [d for d in self._delayed if d[0] > ctx.time_ns]
        for _, _, port, msg in due:
            ctx.emit(port, msg)

    # -- sensors -----------------------------------------------------------------------------------

    def _publish_sensors(self, ctx: StepContext, rover: Rover, terrain: Terrain) -> None:
        now = ctx.time_ns
        if self._imu_every.due(now) and not self.injector.imu_dropout():
            sample = self.imu_model.sample(rover.state.omega_body, rover.specific_force_body(), 0.01)
            self._send(ctx, self.imu, sample, VEHICLE_RX)
        if self._encoder_every.due(now):
            stuck = self.injector.wheels("stuck_encoder")
            self._send(ctx, self.wheels, self.encoders.read(rover.wheel_angles, rover.wheel_rates, stuck), VEHICLE_RX)
            self._send(ctx, self.steering, steering_message(rover), VEHICLE_RX)
        if self._motor_every.due(now):
            self._send(ctx, self.motors, self.motor_model.read(rover), VEHICLE_RX)
        if self._calibration_every.due(now):
            self._publish_calibrations(ctx)
        while self._pending and self._pending[0].due_ns <= now:
            pending = self._pending.popleft()
            self._publish_frame(ctx, pending.camera, pending.frame.result(), pending.index, pending.capture_ns)
        for name, camera in self.cameras.items():
            if self._camera_every[name].due(now):
                self._capture(ctx, name, camera, rover, terrain)

    def _publish_calibrations(self, ctx: StepContext) -> None:
        ports = {"navcam": (self.navcam_left_calibration, self.navcam_right_calibration),
                 "loccam": (self.loccam_left_calibration, self.loccam_right_calibration)}
        identity = np.eye(3)
        for name, camera in self.cameras.items():
            for side, port in zip(("left", "right"), ports[name], strict=True):
                self._send(ctx, port, camera.calibration(side, ctx.time_ns), CAMERAS)
                pose = camera.rig.left_pose(identity, np.zeros(3))
                if side == "right":
                    pose = pose.offset_along_x(camera.rig.baseline_m)
                ctx.emit(self.tf, truth.transform_message(pose.R_world_from_cam, pose.position, ctx.time_ns,
                                                          parent="base_link", child=camera.frame_id(side)))

    def _capture(self, ctx: StepContext, name: str, camera: StereoCamera, rover: Rover, terrain: Terrain) -> None:
        inj = self.injector
        if inj.camera_silent(name, "left") and inj.camera_silent(name, "right"):
            return
        latency_ns = round(self.p.camera_latency_s * 1e9)
        if latency_ns == 0:
            frame = camera.capture(terrain, rover.rotation(), rover.position())
            self._publish_frame(ctx, name, frame, camera.frame_index, ctx.time_ns)
            return
        camera.frame_index += 1
        if self._render_pool is None:
            self._render_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"{self.name}-render")
        job = self._render_pool.submit(camera.render, terrain, rover.rotation(), rover.position())
        self._pending.append(_PendingFrame(ctx.time_ns + latency_ns, name, camera.frame_index, ctx.time_ns, job))

    def _publish_frame(self, ctx: StepContext, name: str, frame: StereoFrame, index: int, capture_ns: int) -> None:
        """Put a taken frame on the bus (through the camera faults active now), stamped with its capture."""
        camera = self.cameras[name]
        inj = self.injector
        if name == "navcam":
            self.last_frame = frame
            if self.p.publish_depth:
                ctx.emit(self.navcam_depth, camera.depth_image("left", frame.left_depth, capture_ns, index))
        ports = {"navcam": (self.navcam_left, self.navcam_right), "loccam": (self.loccam_left, self.loccam_right)}
        for side, data, port in zip(("left", "right"), (frame.left, frame.right), ports[name], strict=True):
            faults = inj.camera_faults(name, side)
            delivered = apply_image_faults(data, faults, self._last_image.get((name, side)), self._rng_faults)
            if delivered is None:
                continue
            if not any(f.kind == "frozen_camera" for f in faults):
                self._last_image[(name, side)] = delivered
            self._send(ctx, port, camera.image(side, delivered, capture_ns, index), CAMERAS)

    def _wait_for_renders(self) -> None:
        """Let pending renders finish (they stay due) before the terrain changes under them."""
        for pending in self._pending:
            pending.frame.result()

    def _cancel_renders(self) -> None:
        for pending in self._pending:
            pending.frame.cancel()
        self._pending.clear()

    def close(self) -> None:
        """Stop the render worker (frames still pending are dropped: the run is over)."""
        self._cancel_renders()
        if self._render_pool is not None:
            self._render_pool.shutdown(wait=True, cancel_futures=True)
            self._render_pool = None

    # -- truth and mission -------------------------------------------------------------------------

    def _initial_scene(self, time_ns: int) -> SceneUpdate:
        terrain = self.terrain
        assert terrain is not None
        rocks = terrain.rock_array()
        shown = rocks[rocks[:, 3] >= self.p.scene_min_rock_height_m] if len(rocks) else rocks
        target = self.scenario.file.target
        if target is not None and len(shown):
            shown = shown[np.hypot(shown[:, 0] - target.x, shown[:, 1] - target.y) > 1e-6]
        ground = terrain.height_at(shown[:, 0], shown[:, 1]) - shown[:, 3] if len(shown) else np.zeros(0)
        entities = [truth.rock_scene("rocks", shown, ground, time_ns)]
        if target is not None:
            t_rows = np.array([[target.x, target.y, target.diameter_m, target.height_m]])
            t_ground = np.array([terrain.height_at(target.x, target.y) - target.height_m])
            entities.append(truth.rock_scene("science_target", t_rows, t_ground, time_ns, color=truth.TARGET_COLOR))
        goal = self.scenario.file.goal
        if goal is not None:
            entities.append(truth.goal_entity(goal.x, goal.y, terrain.height_at(goal.x, goal.y), goal.tolerance_m,
                                              time_ns))
        return truth.scene_update(entities)

    def _publish_truth(self, ctx: StepContext, rover: Rover) -> None:
        st = rover.state
        if self._truth_every.due(ctx.time_ns):
            R, position = rover.rotation(), rover.position()
            ctx.emit(self.truth_pose, truth.pose_message(R, position, ctx.time_ns))
            ctx.emit(self.tf, truth.transform_message(R, position, ctx.time_ns))
            ctx.emit(self.truth_slip, truth.SlipTruth(
                timestamp=Time.from_ns(ctx.time_ns), slip=round(st.slip, 6), lateral_speed_m_s=st.lateral_m_s,
                wheel_speed_m_s=st.wheel_speed_m_s, true_speed_m_s=st.speed_m_s, soil=SOIL_NAMES[st.soil],
                pitch_deg=math.degrees(st.pitch), roll_deg=math.degrees(st.roll), blocked=st.blocked))
        if self._tlm_every.due(ctx.time_ns):
            ctx.tlm(self.x_m, st.x)
            ctx.tlm(self.y_m, st.y)
            ctx.tlm(self.yaw_deg, math.degrees(st.yaw))
            ctx.tlm(self.slip, st.slip)
            ctx.tlm(self.distance_m, rover.distance_m)
            ctx.tlm(self.goal_distance_m, min(self._goal_distance(rover), 1e9))
            ctx.tlm(self.collisions, len(rover.collisions))
            ctx.tlm(self.faults_active, len(self.injector.active))
            ctx.tlm(self.messages_dropped, self.dropped)
            ctx.tlm(self.motor_watchdog, rover.watchdog_tripped)

    def _goal_distance(self, rover: Rover) -> float:
        goal = self.scenario.file.goal
        if goal is None:
            return math.inf
        return math.hypot(rover.state.x - goal.x, rover.state.y - goal.y)

    def _stuck(self, t: float, rover: Rover, dt: float) -> bool:
        """Commanded to move for `stuck_timeout_s` but (almost) not moving: deep sand, a rock, a stall."""
        st = rover.state
        reach = math.hypot(*rover.geometry.footprint_half_extents)
        self._commanded_cum += (abs(st.wheel_speed_m_s) + abs(st.wheel_yaw_rate_rad_s) * reach) * dt
        self._true_cum += (math.hypot(st.speed_m_s, st.lateral_m_s) + abs(st.yaw_rate_rad_s) * reach) * dt
        if t - self._last_progress_t >= 0.5:
            self._last_progress_t = t
            self._progress.append((t, self._commanded_cum, self._true_cum))
        window = self.p.stuck_timeout_s
        while self._progress and self._progress[0][0] < t - window:
            self._progress.popleft()
        if not self._progress or t - self._progress[0][0] < window - 0.5:
            return False
        _, commanded0, true0 = self._progress[0]
        commanded = self._commanded_cum - commanded0
        moved = self._true_cum - true0
        return commanded > 0.1 and moved < 0.05 * commanded

    def _mission_status(self, ctx: StepContext, rover: Rover) -> MissionStatus:
        goal = self.scenario.file.goal
        distance = self._goal_distance(rover)
        return MissionStatus(timestamp=Time.from_ns(ctx.time_ns), distance_m=round(rover.distance_m, 6),
                             goal_reached=goal is not None and distance <= goal.tolerance_m,
                             goal_distance_m=distance, collisions=len(rover.collisions),
                             collision_log=[c.to_dict() for c in rover.collisions], finished=self.finished,
                             outcome=self.outcome or "running", true_slip=round(rover.state.slip, 6))

    def _judge_mission(self, ctx: StepContext, rover: Rover) -> None:
        goal = self.scenario.file.goal
        outcome = ""
        if not self.finished:
            if goal is not None and self._goal_distance(rover) <= goal.tolerance_m:
                outcome = "goal_reached"
            elif self._stuck(ctx.t, rover, ctx.dt):
                outcome = "stuck"
            elif self.p.time_limit_s is not None and ctx.t + ctx.dt > self.p.time_limit_s - 1e-9:
                outcome = "time_limit"
        if outcome:
            self.finished = True
            self.outcome = outcome
            ctx.event(Severity.ACTIVITY_HI if outcome == "goal_reached" else Severity.WARNING_HI, "mission_over",
                      f"mission over: {outcome} after {rover.distance_m:.2f} m, {len(rover.collisions)} collisions",
                      outcome=outcome)
            ctx.emit(self.mission, self._mission_status(ctx, rover))
            if outcome != "time_limit" and (outcome != "goal_reached" or self.p.stop_at_goal):
                ctx.request_stop(f"mission over: {outcome}")
            return
        if self._mission_every.due(ctx.time_ns):
            ctx.emit(self.mission, self._mission_status(ctx, rover))


__all__ = ["SimParams", "Simulator"]

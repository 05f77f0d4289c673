"""CanGateway through the framework: harness tests against a raw peer, and two gateways in one process."""

from __future__ import annotations

import weakref
from collections.abc import Iterator
from typing import Any

import can
import pytest
from can.interfaces import virtual

from bus.can import NODE_FSW, NODE_HARDWARE, VehicleCanCodec, frame_crc, layout_by_name
from bus.can.gateway import CAN_ERR_BUSOFF, CanGateway, CanGatewayParams
from bus.inprocess import InProcessBus
from fsw.deployment import loads
from fsw.messages import Message
from fsw.msgs.core import TelemetryFrame
from fsw.msgs.vehicle import (
    CanFrame,
    ImuSample,
    LocomotionCommand,
    MotorStatus,
    SteeringAngles,
    WheelEncoders,
)
from fsw.params import load_params
from fsw.registry import resolve
from fsw.runtime import System
from fsw.scheduler import ComponentState, RateGroupSpec, Scheduler
from fsw.testing import ComponentHarness

PERIOD_NS = 20_000_000  # 50 Hz
Harness = ComponentHarness

WHEELS_MSG = WheelEncoders(positions_rad=[0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
                           speeds_rad_s=[1.0, -1.0, 0.5, 0.5, 0.0, 2.0])
STEER_MSG = SteeringAngles(angles_rad=[0.3, 0.3, 0.0, 0.0, -0.3, -0.3])
IMU_MSG = ImuSample(gyro=(0.001, -0.002, 0.05), accel=(0.1, 0.0, 3.71), counter=3)
MOTORS_MSG = MotorStatus(currents_a=[1.5, 1.4, 1.6, 1.5, 0.2, 9.0], stalled=[False] * 5 + [True])
COMMAND_MSG = LocomotionCommand(mode="drive", speed_m_s=0.05, curvature_1_m=0.25, command_id=12)


def harness(channel: str, **params: Any) -> ComponentHarness:
    return ComponentHarness(CanGateway, params={"channel": channel, **params}, rate_hz=50, name="gw")


@pytest.fixture
def fsw_side(channel: str) -> Iterator[ComponentHarness]:
    h = harness(channel, role="fsw", silence_timeout_s=0.1)
    h.step()  # opens the python-can bus
    yield h
    gateway(h).close()


def gateway(h: ComponentHarness) -> CanGateway:
    component = h.component
    assert isinstance(component, CanGateway)
    return component


def send_all(peer: can.BusABC, frames: list[can.Message]) -> None:
    for frame in frames:
        peer.send(frame)


def drain(peer: can.BusABC) -> list[can.Message]:
    frames = []
    while (frame := peer.recv(timeout=0.0)) is not None:
        frames.append(frame)
    return frames


def tlm(h: ComponentHarness, channel: str) -> Any:
    return h.telemetry(channel)[-1]


def same_values(a: Message, b: Message, tol: float = 1e-3) -> bool:
    fa = {k: getattr(a, k) for k in a.__struct_fields__ if k != "header"}
    fb = {k: getattr(b, k) for k in b.__struct_fields__ if k != "header"}
    for key, va in fa.items():
        vb = fb[key]
        if isinstance(va, list | tuple):
            if len(va) != len(vb) or any(abs(float(x) - float(y)) > tol for x, y in zip(va, vb, strict=True)):
                return False
        elif isinstance(va, float):
            if abs(va - vb) > tol:
                return False
        elif va != vb:
            return False
    return True


# -- one gateway against a raw peer --------------------------------------------------------------------


def test_fsw_gateway_turns_sensor_frames_into_typed_messages(fsw_side: Harness, peer: can.BusABC,
                                                             channel: str) -> None:
    tx = VehicleCanCodec()
    for msg in (WHEELS_MSG, STEER_MSG, IMU_MSG, MOTORS_MSG):
        send_all(peer, tx.encode(msg))
    fsw_side.step()
    stamp = fsw_side.scheduler.time_ns
    expected = (("wheels", WHEELS_MSG), ("steering", STEER_MSG), ("imu", IMU_MSG), ("motors", MOTORS_MSG))
    for port, sent in expected:
        out = fsw_side.outputs(port)
        assert len(out) == 1 and same_values(out[0], sent), port
        assert out[0].header.stamp_ns == stamp and out[0].header.source == "gw"
    rx_log = fsw_side.outputs("can_rx")
    assert len(rx_log) == 5 + 2 + 2 + 2
    assert all(isinstance(f, CanFrame) and f.direction == "rx" and f.channel == channel
               and f.header.stamp_ns == stamp for f in rx_log)
    assert tlm(fsw_side, "rx_frames") == 11 and tlm(fsw_side, "rejected") == 0 and tlm(fsw_side, "bus_ok")


def test_fsw_gateway_sends_locomotion_commands_and_heartbeats(fsw_side: Harness, peer: can.BusABC) -> None:
    fsw_side.send("locomotion_cmd_in", COMMAND_MSG)
    fsw_side.step()
    frames = drain(peer)
    rx = VehicleCanCodec()
    decoded = [rx.decode(f) for f in frames]
    assert [d for d in decoded if isinstance(d, LocomotionCommand)] and same_values(
        next(d for d in decoded if isinstance(d, LocomotionCommand)), COMMAND_MSG)
    tx_log = fsw_side.outputs("can_tx")
    assert {f.arbitration_id for f in tx_log} == {layout_by_name("LOCO_CMD").frame_id,
                                                  layout_by_name("FSW_HEARTBEAT").frame_id}
    assert all(f.direction == "tx" for f in tx_log)


def test_heartbeat_period_and_state(channel: str, peer: can.BusABC) -> None:
    h = harness(channel, role="fsw", heartbeat_period_s=0.1, silence_timeout_s=1.0)
    h.step()
    rx = VehicleCanCodec()
    first = [rx.decode(f) for f in drain(peer)]
    peer.send(VehicleCanCodec().encode_heartbeat(NODE_HARDWARE, "operational"))
    h.step(10)
    later = [rx.decode(f) for f in drain(peer)]
    gateway(h).close()
    assert [b.state for b in first] == ["init"]  # type: ignore[union-attr]
    assert [b.state for b in later] == ["operational", "operational"]  # type: ignore[union-attr]
    assert all(b.node == NODE_FSW for b in first + later)  # type: ignore[union-attr]
    assert tlm(h, "peer_state") == "operational"
    assert h.events("can_peer_state")


def test_silence_timeout_raises_an_event_and_clears_bus_ok(fsw_side: Harness, peer: can.BusABC) -> None:
    fsw_side.step(4)
    assert tlm(fsw_side, "bus_ok") and not fsw_side.events("can_silence")
    fsw_side.step(3)  # 0.12 s without a frame > 0.1 s timeout
    silence = fsw_side.events("can_silence")
    assert len(silence) == 1 and silence[0].severity == "WARNING_HI" and "ROVER_HW" in silence[0].message
    assert tlm(fsw_side, "bus_ok") is False and tlm(fsw_side, "silence_s") > 0.1
    fsw_side.step(5)
    assert len(fsw_side.events("can_silence")) == 1
    peer.send(VehicleCanCodec().encode_heartbeat(NODE_HARDWARE, "operational"))
    fsw_side.step()
    assert fsw_side.events("can_traffic_resumed") and tlm(fsw_side, "bus_ok") is True


def test_malformed_frames_are_counted_by_reason_and_reported(fsw_side: Harness, peer: can.BusABC) -> None:
    good = VehicleCanCodec().encode(STEER_MSG)
    corrupted = bytearray(good[0].data)
    corrupted[3] ^= 0x10
    loco = layout_by_name("LOCO_CMD")
    high_speed = bytearray(8)
    high_speed[0] = 0x01
    high_speed[2:4] = (30000).to_bytes(2, "little", signed=True)
    high_speed[7] = frame_crc(loco.frame_id, high_speed, 7)
    bad = [
        can.Message(arbitration_id=0x3AB, data=bytes(8), is_extended_id=False),
        can.Message(arbitration_id=good[0].arbitration_id, data=good[0].data[:6], is_extended_id=False),
        can.Message(arbitration_id=good[0].arbitration_id, data=corrupted, is_extended_id=False),
        can.Message(arbitration_id=good[0].arbitration_id, data=good[0].data, is_extended_id=True),
    ]
    send_all(peer, bad)
    fsw_side.step()
    assert fsw_side.runner.state is ComponentState.OK
    assert tlm(fsw_side, "rx_frames") == 4 and tlm(fsw_side, "rejected") == 4
    for reason in ("unknown_id", "bad_length", "bad_checksum", "unsupported"):
        assert tlm(fsw_side, f"rejected_{reason}") == 1, reason
        events = fsw_side.events(f"can_rejected_{reason}")
        assert len(events) == 1 and events[0].args["reason"] == reason
    assert "0x3AB" in fsw_side.events("can_rejected_unknown_id")[0].message
    assert "STEERING" in fsw_side.events("can_rejected_bad_length")[0].message
    assert not fsw_side.outputs("steering")
    assert len(fsw_side.outputs("can_rx")) == 4


def test_out_of_range_frame_from_hardware_is_refused(channel: str, peer: can.BusABC) -> None:
    h = harness(channel, role="hardware")
    h.step()
    loco = layout_by_name("LOCO_CMD")
    data = bytearray(8)
    data[0] = 0x01
    data[2:4] = (30000).to_bytes(2, "little", signed=True)  # 3 m/s
    data[7] = frame_crc(loco.frame_id, data, 7)
    peer.send(can.Message(arbitration_id=loco.frame_id, data=data, is_extended_id=False))
    h.step()
    gateway(h).close()
    assert tlm(h, "rejected_out_of_range") == 1 and not h.outputs("locomotion_cmd")
    assert "Loco_Speed = 3" in h.events("can_rejected_out_of_range")[0].message


def test_rejection_events_are_throttled_but_counts_are_exact(fsw_side: Harness, peer: can.BusABC) -> None:
    send_all(peer, [can.Message(arbitration_id=0x3AB, data=bytes([i]) * 8, is_extended_id=False)
                    for i in range(40)])
    fsw_side.step()
    gateway(fsw_side).close()
    assert tlm(fsw_side, "rejected_unknown_id") == 40
    assert len(fsw_side.events("can_rejected_unknown_id")) < 40


def test_a_lost_frame_does_not_produce_a_mixed_wheel_sample(fsw_side: Harness, peer: can.BusABC) -> None:
    tx = VehicleCanCodec()
    first = tx.encode(WHEELS_MSG)
    second_msg = WheelEncoders(positions_rad=[p + 0.5 for p in WHEELS_MSG.positions_rad],
                               speeds_rad_s=[3.0] * 6)
    second = tx.encode(second_msg)
    send_all(peer, first[:4])  # last page of the first sample lost
    send_all(peer, second)
    fsw_side.step()
    out = fsw_side.outputs("wheels")
    assert len(out) == 1 and same_values(out[0], second_msg)
    assert tlm(fsw_side, "incomplete_samples") == 1 and tlm(fsw_side, "rejected") == 0


def test_send_errors_are_reported_and_clear_bus_ok(fsw_side: Harness,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    bus = gateway(fsw_side).can_bus
    assert bus is not None

    def refuse(msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("transmit buffer full")

    monkeypatch.setattr(bus, "send", refuse)
    fsw_side.send("locomotion_cmd_in", COMMAND_MSG)
    fsw_side.step()
    assert tlm(fsw_side, "tx_errors") >= 1 and tlm(fsw_side, "bus_ok") is False
    event = fsw_side.events("can_tx_error")[0]
    assert event.severity == "WARNING_HI" and "transmit buffer full" in event.message
    assert all(f.arbitration_id != 0x100 for f in fsw_side.outputs("can_tx"))
    monkeypatch.undo()
    fsw_side.send("locomotion_cmd_in", COMMAND_MSG)
    fsw_side.step()
    assert tlm(fsw_side, "bus_ok") is True


def test_bus_off_error_frame_is_a_fault(fsw_side: Harness, peer: can.BusABC) -> None:
    peer.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, dlc=8, data=bytes(8)))
    fsw_side.step()
    assert tlm(fsw_side, "error_frames") == 1 and tlm(fsw_side, "bus_ok") is False
    assert fsw_side.events("can_bus_off")[0].severity == "WARNING_HI"


def test_hardware_role_refuses_values_the_dbc_cannot_carry(channel: str, peer: can.BusABC) -> None:
    h = harness(channel, role="hardware", heartbeat_period_s=0.0)
    h.step()
    h.send("wheels_in", WheelEncoders(positions_rad=[0.0] * 6, speeds_rad_s=[99.0] * 6))
    h.send("locomotion_cmd_in", COMMAND_MSG)
    h.step()
    gateway(h).close()
    assert drain(peer) == []
    assert tlm(h, "encode_refused") == 1 and "WheelSpd_FL = 99" in h.events("can_encode_refused")[0].message
    assert h.events("can_input_ignored")[0].args["port"] == "locomotion_cmd_in"


def test_own_frames_seen_again_are_ignored(fsw_side: Harness, peer: can.BusABC) -> None:
    peer.send(VehicleCanCodec().encode(COMMAND_MSG)[0])
    fsw_side.step()
    assert tlm(fsw_side, "rx_echoes") == 1
    assert tlm(fsw_side, "rx_frames") == 0 and tlm(fsw_side, "rejected") == 0


def test_close_shuts_the_bus_down_and_is_idempotent(channel: str) -> None:
    h = harness(channel)
    h.step()
    assert channel in virtual.channels
    gateway(h).close()
    gateway(h).close()
    assert channel not in virtual.channels and gateway(h).can_bus is None


def test_udp_multicast_needs_a_group_address() -> None:
    h = ComponentHarness(CanGateway, params={"interface": "udp_multicast", "channel": "rover0"}, rate_hz=50)
    h.step()
    assert h.runner.state is ComponentState.FAILED
    assert "multicast group address" in h.runner.last_error


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="role"):
        load_params("gw", CanGatewayParams, {"role": "both"})
    with pytest.raises(ValueError, match="silence_timeout_s"):
        load_params("gw", CanGatewayParams, {"silence_timeout_s": 0.0})


# -- two gateways in one process -----------------------------------------------------------------------


class TwoSides:
    """A hardware-side and a flight-side gateway on one virtual channel, in one scheduler."""

    def __init__(self, channel: str, *, hardware_first: bool) -> None:
        self.bus = InProcessBus()
        self.log: list[tuple[str, Any]] = []
        self.bus.tap(lambda topic, msg: self.log.append((topic, msg)))
        self.scheduler = Scheduler(self.bus, base_rate_hz=50, groups=[RateGroupSpec("io", 50)])
        hw_params = load_params("hw_gw", CanGatewayParams, {"role": "hardware", "channel": channel})
        fsw_params = load_params("fsw_gw", CanGatewayParams, {"role": "fsw", "channel": channel})
        self.hw = CanGateway("hw_gw", hw_params)
        self.fsw = CanGateway("fsw_gw", fsw_params)
        hw_inputs = {p: [f"/sim/{p}"] for p in ("wheels_in", "steering_in", "imu_in", "motors_in")}
        order = [(self.hw, hw_inputs, {"locomotion_cmd": "/sim/locomotion_cmd"}),
                 (self.fsw, {"locomotion_cmd_in": ["/vehicle/locomotion_cmd"]}, {})]
        for component, inputs, outputs in order if hardware_first else order[::-1]:
            self.scheduler.add(component, group="io", inputs=inputs, outputs=outputs)

    def tick(self) -> int:
        """Run one tick; returns the tick's time."""
        now = self.scheduler.tick * self.scheduler.base_period_ns
        self.scheduler.run(max_ticks=1)
        return now

    def on(self, topic: str) -> list[Any]:
        return [m for t, m in self.log if t == topic]

    def close(self) -> None:
        self.hw.close()
        self.fsw.close()


@pytest.mark.parametrize("hardware_first", [True, False])
def test_sensor_messages_cross_from_hardware_to_flight_side(channel: str, hardware_first: bool) -> None:
    sides = TwoSides(channel, hardware_first=hardware_first)
    sides.tick()  # both buses open
    for port, msg in (("wheels_in", WHEELS_MSG), ("steering_in", STEER_MSG), ("imu_in", IMU_MSG),
                      ("motors_in", MOTORS_MSG)):
        sides.bus.publish(f"/sim/{port}", msg)
    sent_at = sides.tick()
    arrived_at = sent_at if hardware_first else sides.tick()
    sides.tick()
    sides.close()
    for topic, msg in (("/vehicle/wheels", WHEELS_MSG), ("/vehicle/steering", STEER_MSG),
                       ("/vehicle/imu", IMU_MSG), ("/vehicle/motors", MOTORS_MSG)):
        out = sides.on(topic)
        assert len(out) == 1 and same_values(out[0], msg), topic
        assert out[0].header.stamp_ns == arrived_at and out[0].header.source == "fsw_gw"
    assert arrived_at - sent_at == (0 if hardware_first else PERIOD_NS)


@pytest.mark.parametrize("hardware_first", [True, False])
def test_locomotion_command_crosses_from_flight_to_hardware_side(channel: str, hardware_first: bool) -> None:
    sides = TwoSides(channel, hardware_first=hardware_first)
    sides.tick()
    sides.bus.publish("/vehicle/locomotion_cmd", COMMAND_MSG)
    sent_at = sides.tick()
    sides.tick()
    sides.close()
    out = sides.on("/sim/locomotion_cmd")
    assert len(out) == 1 and same_values(out[0], COMMAND_MSG, tol=1e-3)
    assert out[0].header.stamp_ns == sent_at + (PERIOD_NS if hardware_first else 0)


def test_two_gateways_run_deterministically_and_stay_healthy(channel: str) -> None:
    def run(name: str) -> list[tuple[str, Any]]:
        sides = TwoSides(name, hardware_first=True)
        for i in range(60):
            imu = ImuSample(gyro=(0.001 * i, 0.0, 0.0), accel=(0.0, 0.0, 3.71), counter=i)
            sides.bus.publish("/sim/imu_in", imu)
            if i % 2 == 0:
                wheels = WheelEncoders(positions_rad=[0.01 * i] * 6, speeds_rad_s=[0.5] * 6)
                sides.bus.publish("/sim/wheels_in", wheels)
            if i % 10 == 0:
                sides.bus.publish("/vehicle/locomotion_cmd", LocomotionCommand(mode="drive", speed_m_s=0.05,
                                                                               command_id=i))
            sides.tick()
        sides.close()
        return [(t, m) for t, m in sides.log if t != "/fsw/timing"]  # wall-clock timings differ

    first, second = run(channel), run(channel)
    assert [(t, repr(m)) for t, m in first] == [(t, repr(m)) for t, m in second]
    frames = {(m.component): m.values for t, m in first if isinstance(m, TelemetryFrame)}
    assert frames["fsw_gw"]["bus_ok"] and frames["hw_gw"]["bus_ok"]
    assert frames["fsw_gw"]["rejected"] == 0 and frames["hw_gw"]["rejected"] == 0
    assert frames["fsw_gw"]["peer_state"] == "operational" and frames["hw_gw"]["peer_state"] == "operational"
    assert len([m for t, m in first if t == "/vehicle/imu"]) == 59
    assert len([m for t, m in first if t == "/sim/locomotion_cmd"]) == 6


def test_deployment_with_both_gateways_in_one_process(channel: str) -> None:
    text = f"""
name = "can-loop"
seed = 3
duration_s = 0.2
[scheduler]
base_rate_hz = 50
[[rate_groups]]
name = "io"
rate_hz = 50
[[components]]
name = "rover_can"
type = "bus.can.gateway:CanGateway"
group = "io"
params = {{ role = "hardware", channel = "{channel}" }}
outputs = {{ locomotion_cmd = "/sim/vehicle/locomotion_cmd" }}
[[components]]
name = "fsw_can"
type = "bus.can.gateway:CanGateway"
group = "io"
params = {{ role = "fsw", channel = "{channel}" }}
[[connections]]
from = "/sim/vehicle/wheels"
to = "rover_can.wheels_in"
[[connections]]
from = "/vehicle/locomotion_cmd"
to = "fsw_can.locomotion_cmd_in"
[[externals]]
topic = "/sim/vehicle/wheels"
type = "WheelEncoders"
[[externals]]
topic = "/vehicle/locomotion_cmd"
type = "LocomotionCommand"
"""
    assert resolve("bus.can.gateway:CanGateway") is CanGateway
    system = System(loads(text, source="can-loop.toml"), record=False)
    seen: list[tuple[str, Any]] = []
    system.bus.tap(lambda topic, msg: seen.append((topic, msg)))
    system.scheduler.run(max_ticks=1)
    system.bus.publish("/sim/vehicle/wheels", WHEELS_MSG)
    system.bus.publish("/vehicle/locomotion_cmd", COMMAND_MSG)
    system.run()
    for component in system.scheduler.runners.values():
        assert isinstance(component.component, CanGateway)
        component.component.close()
    system.close()
    wheels = [m for t, m in seen if t == "/vehicle/wheels"]
    commands = [m for t, m in seen if t == "/sim/vehicle/locomotion_cmd"]
    assert len(wheels) == 1 and same_values(wheels[0], WHEELS_MSG)
    assert len(commands) == 1 and same_values(commands[0], COMMAND_MSG)


def test_a_restarted_gateway_leaves_no_bus_behind(channel: str, peer: can.BusABC) -> None:
    h = ComponentHarness(CanGateway, params={"channel": channel}, rate_hz=50, name="gw")
    h.step()
    first = weakref.ref(gateway(h))
    assert len(virtual.channels[channel]) == 2  # the peer and the gateway
    h.command("fsw.RESTART", component="gw")  # the scheduler drops the old instance for a new one
    h.step()
    assert first() is None and gateway(h).can_bus is not None
    assert len(virtual.channels[channel]) == 2  # the old instance's bus was shut down with it
    gateway(h).close()


def test_stuck_encoder_count():
    from bus.can.gateway import stuck_encoders

    assert stuck_encoders([1.0, 1.1, 0.9, 1.0, 1.05, 0.95]) == 0
    assert stuck_encoders([0.0, 1.1, 0.9, 1.0, 1.05, 0.95]) == 1
    assert stuck_encoders([0.0, 0.0, 0.0, 0.0, 0.0, 0.1]) == 0
    assert stuck_encoders([0.7, -1.3, 0.7, -1.3, 0.7, -1.3]) == 0

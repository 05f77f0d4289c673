"""The DBC and the codec: round trips of every vehicle message, and refusal of malformed frames."""

from __future__ import annotations

import importlib.resources

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.can import (
    NODE_FSW,
    NODE_HARDWARE,
    CanDecodeError,
    CanEncodeError,
    Heartbeat,
    RejectReason,
    VehicleCanCodec,
    decode_frame,
    frame_crc,
    layout_by_name,
    layouts,
    load_database,
)
from fsw.msgs.vehicle import WHEELS, ImuSample, LocomotionCommand, MotorStatus, SteeringAngles, WheelEncoders


def scale(frame: str, signal: str) -> float:
    return layout_by_name(frame).ranges[signal].scale


def in_range(frame: str, signal: str) -> st.SearchStrategy[float]:
    span = layout_by_name(frame).ranges[signal]
    return st.floats(span.minimum, span.maximum, allow_nan=False)


def six(strategy: st.SearchStrategy[float]) -> st.SearchStrategy[list[float]]:
    return st.lists(strategy, min_size=6, max_size=6)


def through(tx: VehicleCanCodec, rx: VehicleCanCodec, msg: object, now_ns: int = 0) -> object:
    """Encode `msg`, decode its frames in order; only the last frame may complete the message."""
    frames = tx.encode(msg)  # type: ignore[arg-type]
    results = [rx.decode(f, now_ns) for f in frames]
    assert all(r is None for r in results[:-1])
    return results[-1]


def close(a: list[float], b: list[float], tol: float) -> bool:
    return len(a) == len(b) and all(abs(x - y) <= tol for x, y in zip(a, b, strict=True))


# -- the DBC -------------------------------------------------------------------------------------------


def test_dbc_is_package_data_with_nodes_and_value_tables() -> None:
    assert importlib.resources.files("bus.can").joinpath("rover.dbc").is_file()
    db = load_database()
    assert {n.name for n in db.nodes} == {NODE_HARDWARE, NODE_FSW}
    assert load_database() is db
    names = {m.name for m in db.messages}
    assert names == {"LOCO_CMD", "IMU", "WHEEL_ENC", "STEERING", "MOTOR_STATUS", "HW_HEARTBEAT",
                     "FSW_HEARTBEAT"}
    for msg in db.messages:
        assert msg.length <= 8 and not msg.is_extended_frame
        assert len(msg.senders) == 1 and msg.senders[0] in (NODE_HARDWARE, NODE_FSW)
        other = NODE_FSW if msg.senders[0] == NODE_HARDWARE else NODE_HARDWARE
        assert msg.receivers == {other}
    mode = db.get_message_by_name("LOCO_CMD").get_signal_by_name("Loco_Mode")
    assert mode.choices is not None and dict(mode.choices) == {0: "stop", 1: "drive", 2: "point_turn"}
    assert db.get_message_by_name("LOCO_CMD").senders == [NODE_FSW]


def test_dbc_units_and_resolutions_are_as_documented() -> None:
    db = load_database()
    gyro = db.get_message_by_name("IMU").get_signal_by_name("ImuGyro_X")
    accel = db.get_message_by_name("IMU").get_signal_by_name("ImuAccel_Z")
    speed = db.get_message_by_name("WHEEL_ENC").get_signal_by_name("WheelSpd_RR")
    assert (gyro.scale, gyro.unit, accel.scale, accel.unit) == (1e-4, "rad/s", 1e-3, "m/s^2")
    assert (speed.scale, speed.length, speed.is_signed, speed.unit) == (1e-3, 16, True, "rad/s")
    wheel_pages = layout_by_name("WHEEL_ENC").pages
    assert sorted(s for names in wheel_pages.values() for s in names) == sorted(
        [f"WheelPos_{w}" for w in WHEELS] + [f"WheelSpd_{w}" for w in WHEELS])


# -- round trips ---------------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(positions=six(st.floats(-838.86, 838.86)), speeds=six(in_range("WHEEL_ENC", "WheelSpd_FL")))
def test_wheel_encoders_round_trip(positions: list[float], speeds: list[float]) -> None:
    msg = WheelEncoders(positions_rad=positions, speeds_rad_s=speeds)
    out = through(VehicleCanCodec(), VehicleCanCodec(), msg)
    assert isinstance(out, WheelEncoders)
    assert close(out.positions_rad, positions, scale("WHEEL_ENC", "WheelPos_FL"))
    assert close(out.speeds_rad_s, speeds, scale("WHEEL_ENC", "WheelSpd_FL"))


@settings(max_examples=30, deadline=None)
@given(start=six(st.floats(-800.0, 800.0)),
       steps=st.lists(six(st.floats(-400.0, 400.0)), min_size=1, max_size=12))
def test_wheel_positions_stay_cumulative_across_wraps(start: list[float], steps: list[list[float]]) -> None:
    tx, rx = VehicleCanCodec(), VehicleCanCodec()
    positions = list(start)
    for step in [[0.0] * 6, *steps]:
        positions = [p + d for p, d in zip(positions, step, strict=True)]
        out = through(tx, rx, WheelEncoders(positions_rad=positions, speeds_rad_s=[0.0] * 6))
        assert isinstance(out, WheelEncoders)
        assert close(out.positions_rad, positions, scale("WHEEL_ENC", "WheelPos_FL"))


@settings(max_examples=60, deadline=None)
@given(angles=six(in_range("STEERING", "SteerAngle_FL")))
def test_steering_round_trip(angles: list[float]) -> None:
    out = through(VehicleCanCodec(), VehicleCanCodec(), SteeringAngles(angles_rad=angles))
    assert isinstance(out, SteeringAngles)
    assert close(out.angles_rad, angles, scale("STEERING", "SteerAngle_FL"))


@settings(max_examples=60, deadline=None)
@given(gyro=st.tuples(*[in_range("IMU", "ImuGyro_X")] * 3),
       accel=st.tuples(*[in_range("IMU", "ImuAccel_X")] * 3), counter=st.integers(0, 15))
def test_imu_round_trip(gyro: tuple[float, float, float], accel: tuple[float, float, float],
                        counter: int) -> None:
    out = through(VehicleCanCodec(), VehicleCanCodec(), ImuSample(gyro=gyro, accel=accel, counter=counter))
    assert isinstance(out, ImuSample)
    assert close(list(out.gyro), list(gyro), scale("IMU", "ImuGyro_X"))
    assert close(list(out.accel), list(accel), scale("IMU", "ImuAccel_X"))
    assert out.counter == counter


def test_imu_counter_is_carried_modulo_16() -> None:
    msg = ImuSample(gyro=(0, 0, 0), accel=(0, 0, 3.7), counter=37)
    out = through(VehicleCanCodec(), VehicleCanCodec(), msg)
    assert isinstance(out, ImuSample) and out.counter == 37 % 16


@settings(max_examples=60, deadline=None)
@given(currents=six(in_range("MOTOR_STATUS", "MotorCurrent_FL")), stalled=st.lists(st.booleans(), min_size=6,
                                                                                    max_size=6))
def test_motor_status_round_trip(currents: list[float], stalled: list[bool]) -> None:
    out = through(VehicleCanCodec(), VehicleCanCodec(), MotorStatus(currents_a=currents, stalled=stalled))
    assert isinstance(out, MotorStatus)
    assert close(out.currents_a, currents, scale("MOTOR_STATUS", "MotorCurrent_FL"))
    assert out.stalled == stalled


@settings(max_examples=80, deadline=None)
@given(mode=st.sampled_from(["stop", "drive", "point_turn"]), speed=in_range("LOCO_CMD", "Loco_Speed"),
       curvature=in_range("LOCO_CMD", "Loco_Curvature"), turn_rate=in_range("LOCO_CMD", "Loco_TurnRate"),
       command_id=st.integers(0, 255))
def test_locomotion_command_round_trip(mode: str, speed: float, curvature: float, turn_rate: float,
                                       command_id: int) -> None:
    msg = LocomotionCommand(mode=mode, speed_m_s=speed, curvature_1_m=curvature, turn_rate_rad_s=turn_rate,
                            command_id=command_id)
    out = through(VehicleCanCodec(), VehicleCanCodec(), msg)
    assert isinstance(out, LocomotionCommand)
    assert out.mode == mode and out.command_id == command_id
    assert abs(out.speed_m_s - speed) <= scale("LOCO_CMD", "Loco_Speed")
    assert abs(out.curvature_1_m - curvature) <= scale("LOCO_CMD", "Loco_Curvature")
    assert abs(out.turn_rate_rad_s - turn_rate) <= scale("LOCO_CMD", "Loco_TurnRate")


def test_heartbeat_round_trip_and_counter_advances() -> None:
    tx, rx = VehicleCanCodec(), VehicleCanCodec()
    states = ("init", "operational", "fault")
    beats = [rx.decode(tx.encode_heartbeat(NODE_HARDWARE, state)) for state in states]
    assert beats == [Heartbeat(NODE_HARDWARE, "init", 0), Heartbeat(NODE_HARDWARE, "operational", 1),
                     Heartbeat(NODE_HARDWARE, "fault", 2)]
    with pytest.raises(CanEncodeError, match="asleep"):
        tx.encode_heartbeat(NODE_FSW, "asleep")


def test_counter_wraps_after_16_samples() -> None:
    tx = VehicleCanCodec()
    frames = [tx.encode(SteeringAngles(angles_rad=[0.01 * i] * 6))[0] for i in range(18)]
    counters = [decode_frame(f).counter for f in frames]
    assert counters == [*range(16), 0, 1]


def test_command_id_is_carried_modulo_256() -> None:
    out = through(VehicleCanCodec(), VehicleCanCodec(), LocomotionCommand(mode="stop", command_id=256 + 7))
    assert isinstance(out, LocomotionCommand) and out.command_id == 7


# -- refusing what cannot be sent ----------------------------------------------------------------------


@pytest.mark.parametrize(("msg", "needle"), [
    (WheelEncoders(positions_rad=[0.0] * 5, speeds_rad_s=[0.0] * 6), "positions_rad has 5 entries"),
    (WheelEncoders(positions_rad=[0.0] * 6, speeds_rad_s=[0.0] * 5 + [25.0]), "WheelSpd_RR = 25"),
    (WheelEncoders(positions_rad=[float("nan")] + [0.0] * 5, speeds_rad_s=[0.0] * 6), r"positions_rad\[FL\]"),
    (SteeringAngles(angles_rad=[2.0] * 6), "SteerAngle_FL = 2 is outside the DBC range"),
    (ImuSample(gyro=(0.0, 0.0, float("inf")), accel=(0.0, 0.0, 0.0)), "ImuGyro_Z = inf"),
    (MotorStatus(currents_a=[0.0] * 6, stalled=[False] * 7), "stalled has 7 entries"),
    (LocomotionCommand(mode="reverse"), "'reverse' is not one of stop, drive, point_turn"),
    (LocomotionCommand(mode="drive", speed_m_s=1.5), "Loco_Speed = 1.5"),
    (LocomotionCommand(mode="drive", command_id="7"), "LocomotionCommand"),  # type: ignore[arg-type]
    (SteeringAngles(angles_rad=["left"] * 6),  # type: ignore[list-item]
     "SteerAngle_FL = 'left' is not a number"),
])
def test_encode_refuses_bad_values_naming_them(msg: object, needle: str) -> None:
    with pytest.raises(CanEncodeError, match=needle) as info:
        VehicleCanCodec().encode(msg)  # type: ignore[arg-type]
    assert isinstance(info.value, ValueError)
    assert type(msg).__name__ in str(info.value)


# -- refusing malformed frames -------------------------------------------------------------------------


def signed_frame(name: str, data: bytes | bytearray) -> can.Message:
    """A frame of `name` with `data` and a correct CRC (as a buggy but well-behaved sender would send)."""
    layout = layout_by_name(name)
    payload = bytearray(data)
    payload[layout.crc_index] = frame_crc(layout.frame_id, payload, layout.crc_index)
    return can.Message(arbitration_id=layout.frame_id, data=payload, is_extended_id=False)


def reason_of(frame: can.Message, codec: VehicleCanCodec | None = None) -> CanDecodeError:
    with pytest.raises(CanDecodeError) as info:
        (codec or VehicleCanCodec()).decode(frame)
    return info.value


def test_unknown_id_is_refused() -> None:
    err = reason_of(can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False))
    assert err.reason is RejectReason.UNKNOWN_ID and "0x123" in str(err)


def test_wrong_length_is_refused_naming_the_frame() -> None:
    good = VehicleCanCodec().encode(SteeringAngles(angles_rad=[0.1] * 6))[0]
    short = can.Message(arbitration_id=good.arbitration_id, data=good.data[:7], is_extended_id=False)
    err = reason_of(short)
    assert err.reason is RejectReason.BAD_LENGTH
    assert "STEERING" in str(err) and "0x210" in str(err) and "7 data bytes" in str(err)


def test_out_of_range_signal_is_refused_naming_it() -> None:
    good = VehicleCanCodec().encode(LocomotionCommand(mode="drive", speed_m_s=0.1))[0]
    data = bytearray(good.data)
    data[2:4] = (20000).to_bytes(2, "little", signed=True)  # 2.0 m/s, DBC max is 1 m/s
    err = reason_of(signed_frame("LOCO_CMD", data))
    assert err.reason is RejectReason.OUT_OF_RANGE and "Loco_Speed = 2" in str(err)


def test_undefined_mode_value_is_refused() -> None:
    data = bytearray(VehicleCanCodec().encode(LocomotionCommand(mode="stop"))[0].data)
    data[0] = (data[0] & 0xF0) | 3
    assert reason_of(signed_frame("LOCO_CMD", data)).reason is RejectReason.OUT_OF_RANGE


def test_undefined_page_is_refused() -> None:
    data = bytearray(VehicleCanCodec().encode(SteeringAngles(angles_rad=[0.1] * 6))[0].data)
    data[0] = (data[0] & 0xF0) | 7
    err = reason_of(signed_frame("STEERING", data))
    assert err.reason is RejectReason.BAD_MUX and "Steer_Page = 7" in str(err)


def test_unsupported_frame_kinds_are_refused() -> None:
    good = VehicleCanCodec().encode(SteeringAngles(angles_rad=[0.1] * 6))[0]
    extended = can.Message(arbitration_id=good.arbitration_id, data=good.data, is_extended_id=True)
    remote = can.Message(arbitration_id=good.arbitration_id, is_remote_frame=True, dlc=8,
                         is_extended_id=False)
    assert reason_of(extended).reason is RejectReason.UNSUPPORTED
    assert reason_of(remote).reason is RejectReason.UNSUPPORTED


def test_repeated_frame_is_refused_as_a_stale_counter() -> None:
    rx = VehicleCanCodec()
    frame = VehicleCanCodec().encode(LocomotionCommand(mode="drive", speed_m_s=0.1))[0]
    assert isinstance(rx.decode(frame), LocomotionCommand)
    err = reason_of(frame, rx)
    assert err.reason is RejectReason.BAD_COUNTER and "did not advance" in str(err)


ALL_FRAMES = [f for msg in (
    WheelEncoders(positions_rad=[1.0, -2.0, 3.0, 4.0, 5.0, 6.0], speeds_rad_s=[0.5] * 6),
    SteeringAngles(angles_rad=[0.1, -0.2, 0.3, 0.0, 0.5, -0.6]),
    ImuSample(gyro=(0.01, -0.02, 0.03), accel=(0.1, 0.2, 3.71), counter=4),
    MotorStatus(currents_a=[1.0, 2.0, -3.0, 0.0, 5.0, 6.0], stalled=[False, True] * 3),
    LocomotionCommand(mode="point_turn", turn_rate_rad_s=0.2, command_id=9),
) for f in VehicleCanCodec().encode(msg)] + [VehicleCanCodec().encode_heartbeat(NODE_FSW, "operational")]


@settings(max_examples=200, deadline=None)
@given(index=st.integers(0, len(ALL_FRAMES) - 1), position=st.integers(0, 7), flip=st.integers(1, 255))
def test_any_corrupted_byte_is_caught_by_the_checksum(index: int, position: int, flip: int) -> None:
    good = ALL_FRAMES[index]
    data = bytearray(good.data)
    data[position % len(data)] ^= flip
    err = reason_of(can.Message(arbitration_id=good.arbitration_id, data=data, is_extended_id=False))
    assert err.reason is RejectReason.BAD_CHECKSUM and "CRC" in str(err)


@settings(max_examples=300, deadline=None)
@given(arbitration_id=st.sampled_from([*layouts(), 0x000, 0x7FF]), data=st.binary(max_size=8))
def test_arbitrary_bytes_never_crash_the_decoder(arbitration_id: int, data: bytes) -> None:
    rx = VehicleCanCodec()
    try:
        rx.decode(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))
    except CanDecodeError as exc:
        assert exc.reason in RejectReason
        assert f"0x{arbitration_id:03X}" in str(exc)


def test_frames_are_recognised_only_with_their_own_id() -> None:
    frame = VehicleCanCodec().encode(SteeringAngles(angles_rad=[0.1] * 6))[0]
    other_id = layout_by_name("MOTOR_STATUS").frame_id
    moved = can.Message(arbitration_id=other_id, data=frame.data, is_extended_id=False)
    assert reason_of(moved).reason is RejectReason.BAD_CHECKSUM


# -- multi-frame assembly ------------------------------------------------------------------------------


def wheel_sample(value: float) -> WheelEncoders:
    return WheelEncoders(positions_rad=[value + i for i in range(6)], speeds_rad_s=[value / 10] * 6)


def test_a_lost_page_drops_that_sample_and_never_mixes() -> None:
    tx, rx = VehicleCanCodec(), VehicleCanCodec()
    a, b = tx.encode(wheel_sample(1.0)), tx.encode(wheel_sample(2.0))
    results = [rx.decode(f) for f in a[:2] + a[3:]]  # page 2 of sample A lost
    results += [rx.decode(f) for f in b]
    assert results[:-1] == [None] * (len(results) - 1)
    out = results[-1]
    assert isinstance(out, WheelEncoders)
    assert close(out.positions_rad, wheel_sample(2.0).positions_rad, 1e-4)
    assert close(out.speeds_rad_s, wheel_sample(2.0).speeds_rad_s, 1e-3)
    assert rx.incomplete_samples == 1


def test_pages_of_two_samples_are_not_joined() -> None:
    tx, rx = VehicleCanCodec(), VehicleCanCodec()
    a, b = tx.encode(wheel_sample(1.0)), tx.encode(wheel_sample(2.0))
    assert [rx.decode(f) for f in a[:3] + b[3:]] == [None] * 5
    assert rx.incomplete_samples == 1


def test_imu_gyro_and_accel_come_from_the_same_sample() -> None:
    tx, rx = VehicleCanCodec(), VehicleCanCodec()
    first = tx.encode(ImuSample(gyro=(0.1, 0.0, 0.0), accel=(1.0, 0.0, 0.0), counter=1))
    second = tx.encode(ImuSample(gyro=(0.2, 0.0, 0.0), accel=(2.0, 0.0, 0.0), counter=2))
    assert rx.decode(first[0]) is None          # gyro of sample 1; its accel is lost
    assert rx.decode(second[1]) is None         # accel of sample 2 alone is not joined to gyro 1
    third = tx.encode(ImuSample(gyro=(0.3, 0.0, 0.0), accel=(3.0, 0.0, 0.0), counter=3))
    assert rx.decode(third[0]) is None
    out = rx.decode(third[1])
    assert isinstance(out, ImuSample) and out.counter == 3
    assert abs(out.gyro[0] - 0.3) < 1e-4 and abs(out.accel[0] - 3.0) < 1e-3


def test_same_counter_sixteen_samples_later_is_not_joined() -> None:
    tx, rx = VehicleCanCodec(max_sample_span_ns=100_000_000), VehicleCanCodec(max_sample_span_ns=100_000_000)
    early = tx.encode(SteeringAngles(angles_rad=[0.1] * 6))
    for i in range(15):
        tx.encode(SteeringAngles(angles_rad=[0.2 + 0.01 * i] * 6))  # lost on the bus
    late = tx.encode(SteeringAngles(angles_rad=[0.5] * 6))
    assert decode_frame(early[0]).counter == decode_frame(late[1]).counter
    assert rx.decode(early[0], now_ns=0) is None
    assert rx.decode(late[1], now_ns=320_000_000) is None
    assert rx.incomplete_samples == 1


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(sorted(lay.name for lay in layouts().values())),
       payload=st.binary(min_size=8, max_size=8))
def test_arbitrary_payloads_with_a_valid_crc_decode_or_are_refused_cleanly(name: str, payload: bytes) -> None:
    layout = layout_by_name(name)
    frame = signed_frame(name, payload[: layout.length])
    try:
        out = VehicleCanCodec().decode(frame)
    except CanDecodeError as exc:
        assert exc.reason in (RejectReason.BAD_MUX, RejectReason.OUT_OF_RANGE)
        assert name in str(exc)
    else:
        assert out is None or layout.page_count == 1

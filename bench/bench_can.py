"""CAN round trip on the python-can virtual bus: DBC encode -> send -> receive on the other bus -> decode.

Baseline, measured in the same run: a bare python-can virtual send/recv of a raw 8-byte frame, no DBC.
Figures are medians over interleaved repeats, by wall time and by CPU time (the machine is shared and
noisy; CPU time leaves out waiting for a core). Target: <= 50 us per single-frame message round trip
(LOCO_CMD).

Run: .venv/bin/python bench/bench_can.py
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import can

from bus.can import VehicleCanCodec, VehicleMessage
from fsw.msgs.vehicle import ImuSample, LocomotionCommand, MotorStatus, SteeringAngles, WheelEncoders
from fsw.provenance import banner

REPEATS = 15
OPS = 1000
TARGET_US = 50.0


def interleaved_medians(batches: dict[str, Callable[[int], None]], ops: int = OPS,
                        repeats: int = REPEATS) -> dict[str, tuple[float, float]]:
    """(wall, CPU) median microseconds per operation of each batch.

    The batches take turns in every repeat, so a burst of load from other processes hits the baseline and
    the measured cases alike. CPU time (`process_time`) leaves out the time this process waited for a
    core, which on a shared 2-core machine is most of the difference between runs.
    """
    for run_batch in batches.values():
        run_batch(ops // 10)  # warm up
    wall: dict[str, list[float]] = {name: [] for name in batches}
    cpu: dict[str, list[float]] = {name: [] for name in batches}
    for _ in range(repeats):
        for name, run_batch in batches.items():
            wall_start, cpu_start = time.perf_counter(), time.process_time()
            run_batch(ops)
            cpu[name].append((time.process_time() - cpu_start) / ops * 1e6)
            wall[name].append((time.perf_counter() - wall_start) / ops * 1e6)
    return {name: (statistics.median(wall[name]), statistics.median(cpu[name])) for name in batches}


def raw_round_trip(tx: can.BusABC, rx: can.BusABC) -> Callable[[int], None]:
    frame = can.Message(arbitration_id=0x100, data=bytes(range(8)), is_extended_id=False)

    def batch(n: int) -> None:
        for _ in range(n):
            tx.send(frame, timeout=0.0)
            if rx.recv(timeout=0.0) is None:
                raise RuntimeError("raw frame lost on the virtual bus")

    return batch


def sample(kind: str, i: int) -> VehicleMessage:
    """A varying, in-range message of each kind (so no frame repeats the previous one)."""
    x = (i % 1000) * 1e-3
    if kind == "WheelEncoders":
        return WheelEncoders(positions_rad=[x + w for w in range(6)], speeds_rad_s=[0.5 + x] * 6)
    if kind == "SteeringAngles":
        return SteeringAngles(angles_rad=[0.3 * x] * 6)
    if kind == "ImuSample":
        return ImuSample(gyro=(0.01 * x, 0.0, 0.1), accel=(0.1, 0.0, 3.71), counter=i)
    if kind == "MotorStatus":
        return MotorStatus(currents_a=[1.0 + x] * 6, stalled=[False] * 6)
    return LocomotionCommand(mode="drive", speed_m_s=0.05 + 0.01 * x, curvature_1_m=0.1, command_id=i)


def dbc_round_trip(tx: can.BusABC, rx: can.BusABC, kind: str) -> Callable[[int], None]:
    encoder, decoder = VehicleCanCodec(), VehicleCanCodec()
    counter = [0]

    def batch(n: int) -> None:
        messages = [sample(kind, counter[0] + i) for i in range(n)]
        counter[0] += n
        completed = 0
        for msg in messages:
            for frame in encoder.encode(msg):
                tx.send(frame, timeout=0.0)
            while (received := rx.recv(timeout=0.0)) is not None:
                if decoder.decode(received) is not None:
                    completed += 1
        if completed != n:
            raise RuntimeError(f"{kind}: {completed} of {n} messages came through")

    return batch


def codec_only(kind: str) -> dict[str, Callable[[int], None]]:
    """Encode-only and decode-only batches for one message kind, no bus."""
    encoder, decoder = VehicleCanCodec(), VehicleCanCodec()
    encoded: list[list[can.Message]] = []

    def encode(n: int) -> None:
        encoded.clear()
        encoded.extend(encoder.encode(sample(kind, i)) for i in range(n))

    def decode(n: int) -> None:
        for frames in encoded[:n]:
            for frame in frames:
                decoder.decode(frame)

    return {f"{kind} encode": encode, f"{kind} decode": decode}


KINDS = ("LocomotionCommand", "ImuSample", "SteeringAngles", "MotorStatus", "WheelEncoders")


def main() -> None:
    tx = can.Bus(interface="virtual", channel="bench-can", receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel="bench-can", receive_own_messages=False)
    try:
        batches = {"baseline": raw_round_trip(tx, rx)}
        batches.update({kind: dbc_round_trip(tx, rx, kind) for kind in KINDS})
        batches.update(codec_only("LocomotionCommand"))
        us = interleaved_medians(batches)
    finally:
        tx.shutdown()
        rx.shutdown()
    print(f"python-can {can.__version__}, virtual bus; median over {REPEATS} interleaved repeats of "
          f"{OPS} ops; us = microseconds (wall / CPU)")
    base_wall, base_cpu = us["baseline"]
    print(f"{'baseline raw frame':<20}{1:>7}{base_wall:>9.1f} /{base_cpu:>6.1f}   (send + recv, no DBC)")
    header = f"{'DBC round trip':<20}{'frames':>7}{'us/message':>17}{'us/frame (CPU)':>16}"
    print(f"{header}{'CPU/frame vs raw':>18}")
    for kind in KINDS:
        n_frames = len(VehicleCanCodec().encode(sample(kind, 0)))
        wall, cpu = us[kind]
        print(f"{kind:<20}{n_frames:>7}{wall:>9.1f} /{cpu:>6.1f}{cpu / n_frames:>16.1f}"
              f"{cpu / n_frames / base_cpu:>17.2f}x")
    loco_wall, loco_cpu = us["LocomotionCommand"]
    enc, dec = us["LocomotionCommand encode"][1], us["LocomotionCommand decode"][1]
    print()
    print(f"LocomotionCommand (CPU): codec encode {enc:.1f} us + decode {dec:.1f} us, "
          f"bus and the rest {loco_cpu - enc - dec:.1f} us")
    verdict = "meets" if loco_cpu <= TARGET_US else "MISSES"
    print(f"single-frame DBC round trip: {loco_cpu:.1f} us CPU ({loco_wall:.1f} us wall) {verdict} the "
          f"target <= {TARGET_US:.0f} us; {loco_cpu / base_cpu:.2f}x the raw python-can round trip "
          f"({loco_wall / base_wall:.2f}x by wall time)")


if __name__ == "__main__":
    print(banner("bench_can"))
    main()

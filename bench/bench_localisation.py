"""Benchmark of the rover localisation filter.

1. Filter step time (IMU predict + wheel-odometry update, median µs) of the flight filter (its predict and
   update on filterpy's KalmanFilter) beside today's reference filter (`reference_ekf`, its own numpy
   maths), interleaved in the same loop, and a bare filterpy ``KalmanFilter.predict/update`` of the same
   size as the floor. Target: step <= 100 µs. Where the flight step's time goes: the share spent inside
   filterpy's ``predict``/``update`` (timed around those calls).
2. The Localiser component's 50 Hz step (median µs) on a recorded run (``--recording DIR``, made with
   ``fsw run --scenario default --duration 120 --out DIR``), replayed through today's component (reference
   filter, full output propagation) and the flight one. Target: <= 200 µs.
3. Final position error (% of distance) over a simulated drive with slip patches, wheel+IMU alone
   against wheel+IMU+VO, over several seeds.

Run: ``.venv/bin/python bench/bench_localisation.py [--seeds 5] [--distance 100] [--recording DIR]``
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
from filterpy.kalman import KalmanFilter

from components.localisation import InitialState, RoverEKF
from components.localisation.reference_ekf import ReferenceEKF
from components.localisation.simulate import (
    SimConfig,
    SimulatedDrive,
    SlipPatch,
    ekf_params_for,
    run_filter,
    simulate_drive,
)
from fsw.provenance import banner

SLIP_PATCHES = (SlipPatch(20.0, 30.0, 0.3), SlipPatch(50.0, 60.0, 0.5), SlipPatch(75.0, 82.0, 0.2))


def _median_us(samples_ns: list[int]) -> float:
    return statistics.median(samples_ns) / 1e3


class _TimedKalmanFilter(KalmanFilter):
    """filterpy's KalmanFilter with the time spent in its own predict and update added up (bench only)."""

    spent_ns = 0

    def predict(self, *args: Any, **kwargs: Any) -> None:
        start = time.perf_counter_ns()
        super().predict(*args, **kwargs)
        _TimedKalmanFilter.spent_ns += time.perf_counter_ns() - start

    def update(self, *args: Any, **kwargs: Any) -> None:
        start = time.perf_counter_ns()
        super().update(*args, **kwargs)
        _TimedKalmanFilter.spent_ns += time.perf_counter_ns() - start


def _one_drive(drive: SimulatedDrive, ekf: Any, samples: dict[str, list[int]], prefix: str,
               baseline: KalmanFilter | None, rng: np.random.Generator) -> None:
    """Feed a drive to ``ekf`` and add the per-call times (ns) to ``samples[prefix + name]``."""
    clock = time.perf_counter_ns
    vo_by_tick = {sample.tick: sample for sample in drive.vo}
    wheel_index = 0
    for i in range(drive.imu.tick.size):
        tick = int(drive.imu.tick[i])
        t = float(drive.imu.t[i])
        gyro, accel = drive.imu.gyro[i], drive.imu.accel[i]
        filterpy_before = _TimedKalmanFilter.spent_ns
        start = clock()
        ekf.predict_imu(t, gyro, accel)
        predicted = clock()
        if tick % 2 == 0:
            v = float(drive.wheel.v_forward[wheel_index])
            w = float(drive.wheel.yaw_rate[wheel_index])
            wheel_index += 1
            ekf.update_wheel_odometry(t, v, w)
            updated = clock()
            samples[prefix + "wheel"].append(updated - predicted)
            samples[prefix + "step"].append(updated - start)
            samples[prefix + "inside filterpy"].append(_TimedKalmanFilter.spent_ns - filterpy_before)
            if baseline is not None:
                z = rng.normal(size=4)
                base_start = clock()
                baseline.predict()
                baseline.update(z)
                samples["baseline"].append(clock() - base_start)
        samples[prefix + "predict"].append(predicted - start)
        if tick == drive.vo_frame_ticks[0]:
            ekf.mark_camera_frame(t)
        elif tick in vo_by_tick:
            s = vo_by_tick[tick]
            vo_start = clock()
            ekf.update_visual_odometry(s.t, s.R, s.t_vec, s.cov, s.t_prev)
            samples[prefix + "vo"].append(clock() - vo_start)
        if tick % 10 == 0:
            gravity_start = clock()
            ekf.update_attitude_from_accel(t)
            samples[prefix + "gravity"].append(clock() - gravity_start)


def time_filter_steps(drive: SimulatedDrive, repeats: int) -> dict[str, float]:
    """Per-call medians (µs) of both filters' operations, alternating drives, and the filterpy baseline."""
    config = drive.config
    params = ekf_params_for(config, vo_timeout_s=None)
    rng = np.random.default_rng(0)
    dt = 1.0 / config.imu_rate_hz
    samples: dict[str, list[int]] = {}
    for prefix in ("", "ref "):
        for name in ("predict", "wheel", "step", "vo", "gravity", "inside filterpy"):
            samples[prefix + name] = []
    samples["baseline"] = []
    truth = drive.truth
    initial = InitialState(position=tuple(truth.position[0]), quaternion=tuple(truth.quaternion[0]))
    for _ in range(repeats):
        baseline = KalmanFilter(dim_x=23, dim_z=4)
        baseline.F = np.eye(23) + dt * np.eye(23, k=6)
        baseline.Q = 1e-6 * np.eye(23)
        baseline.H = rng.normal(size=(4, 23))
        baseline.R = 1e-4 * np.eye(4)
        ekf = RoverEKF(params, initial)
        ekf.kf.__class__ = _TimedKalmanFilter
        _one_drive(drive, ekf, samples, "", baseline, rng)
        _one_drive(drive, ReferenceEKF(params, initial), samples, "ref ", None, rng)
    return {name: _median_us(values) for name, values in samples.items() if values}


def time_component_steps(recording: Path, repeats: int) -> dict[str, float]:
    """Median Localiser step (µs) replaying a recording through today's component and the flight one."""
    from bench_filter_consistency import (
        _MeasuredLocaliser,
        _ReferenceLocaliser,
        localiser_params,
        recorded_inputs,
        replay,
    )

    from fsw.telemetry_file import TelemetryFile

    tf = TelemetryFile(recording / "telemetry.mcap")
    params = localiser_params(tf)
    inputs = recorded_inputs(tf)
    steps: dict[str, list[int]] = {"flight": [], "today": []}
    for _ in range(repeats):
        for label, cls in (("flight", _MeasuredLocaliser), ("today", _ReferenceLocaliser)):
            _, component = replay(inputs, params, cls)
            steps[label].extend(component.step_ns)
    return {label: _median_us(values) for label, values in steps.items()}


def position_error_pct(drive: SimulatedDrive, use_vo: bool) -> float:
    params = ekf_params_for(drive.config, vo_timeout_s=None)
    run = run_filter(drive, params, use_vo=use_vo, record_every=10_000_000)
    final = run.final.position
    truth = drive.truth.position[-1]
    return 100.0 * float(np.linalg.norm(final - truth)) / float(drive.truth.distance[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5, help="simulated drives for the accuracy part")
    parser.add_argument("--distance", type=float, default=100.0, help="drive length, m")
    parser.add_argument("--timing-repeats", type=int, default=3)
    parser.add_argument("--component-repeats", type=int, default=1)
    parser.add_argument("--recording", type=Path, default=None, help="a recorded run directory (telemetry.mcap)")
    args = parser.parse_args()

    start = time.perf_counter()
    timing_drive = simulate_drive(SimConfig(distance_m=20.0), np.random.default_rng(100))
    m = time_filter_steps(timing_drive, args.timing_repeats)
    print("\nFilter step time (median over all calls, µs)     flight (filterpy)   today (reference)   ratio")
    for name, label in (("predict", "predict_imu"), ("wheel", "update_wheel_odometry"),
                        ("step", "step = predict + wheel update"), ("vo", "update_visual_odometry"),
                        ("gravity", "update_attitude_from_accel")):
        print(f"  {label:40} {m[name]:12.1f} {m['ref ' + name]:19.1f} {m[name] / m['ref ' + name]:9.2f}")
    step = m["step"]
    print(f"  flight step target <= 100 µs: {'met' if step <= 100 else f'NOT met, by {step - 100:.0f} µs'}")
    print(f"  of the flight step, inside filterpy's predict+update: {m['inside filterpy']:.1f} µs "
          f"({100 * m['inside filterpy'] / step:.0f} %); the rest is the error-state model around it")
    print(f"  bare filterpy KalmanFilter 23x4 predict+update (floor): {m['baseline']:.1f} µs")

    if args.recording is not None and (args.recording / "telemetry.mcap").exists():
        c = time_component_steps(args.recording, args.component_repeats)
        print(f"\nLocaliser component step (50 Hz), replaying {args.recording} (median µs)")
        print(f"  flight {c['flight']:.0f}   today {c['today']:.0f}   ratio {c['flight'] / c['today']:.2f}   "
              f"target <= 200: {'met' if c['flight'] <= 200 else 'NOT met'}")
    else:
        print("\nLocaliser component step: no --recording given (make one with `fsw run --scenario default "
              "--duration 120 --out DIR`)")

    print(f"\nFinal position error over a {args.distance:.0f} m drive with slip patches {SLIP_PATCHES}")
    print("  seed   wheel+IMU %   wheel+IMU+VO %   ratio")
    wheel_only, with_vo = [], []
    config = SimConfig(distance_m=args.distance, slip_patches=SLIP_PATCHES)
    for seed in range(args.seeds):
        drive = simulate_drive(config, np.random.default_rng(seed))
        a = position_error_pct(drive, use_vo=False)
        b = position_error_pct(drive, use_vo=True)
        wheel_only.append(a)
        with_vo.append(b)
        print(f"  {seed:4d}   {a:11.2f}   {b:14.2f}   {b / a:5.3f}")
    a_median, b_median = statistics.median(wheel_only), statistics.median(with_vo)
    print(f"  median {a_median:9.2f}   {b_median:14.2f}   {b_median / a_median:5.3f}")
    print(f"\nTotal bench time {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    print(banner("bench_localisation"))
    main()

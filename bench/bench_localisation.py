"""Benchmark of the rover localisation filter.

1. Filter step time (IMU predict + wheel-odometry update, median µs) beside a baseline measured in the
   same run and the same loop: filterpy's ``KalmanFilter.predict/update`` on a linear system of the same
   size (22 states, 4 measurements). Target: step <= 100 µs.
2. Final position error (% of distance) over a simulated drive with slip patches, wheel+IMU alone
   against wheel+IMU+VO, over several seeds.

Run: ``.venv/bin/python bench/bench_localisation.py [--seeds 5] [--distance 100]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from components.localisation import InitialState, RoverEKF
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


def time_filter_steps(drive: SimulatedDrive, repeats: int) -> dict[str, float]:
    """Per-call medians (µs) of the filter's operations, interleaved with the filterpy baseline."""
    from filterpy.kalman import KalmanFilter

    config = drive.config
    params = ekf_params_for(config, vo_timeout_s=None)
    rng = np.random.default_rng(0)
    dt = 1.0 / config.imu_rate_hz
    samples: dict[str, list[int]] = {"predict": [], "wheel": [], "step": [], "vo": [], "gravity": [], "baseline": []}
    clock = time.perf_counter_ns
    for _ in range(repeats):
        truth = drive.truth
        ekf = RoverEKF(params, InitialState(position=tuple(truth.position[0]), quaternion=tuple(truth.quaternion[0])))
        baseline = KalmanFilter(dim_x=22, dim_z=4)
        baseline.F = np.eye(22) + dt * np.eye(22, k=6)
        baseline.Q = 1e-6 * np.eye(22)
        baseline.H = rng.normal(size=(4, 22))
        baseline.R = 1e-4 * np.eye(4)
        vo_by_tick = {sample.tick: sample for sample in drive.vo}
        wheel_index = 0
        for i in range(drive.imu.tick.size):
            tick = int(drive.imu.tick[i])
            t = float(drive.imu.t[i])
            gyro, accel = drive.imu.gyro[i], drive.imu.accel[i]
            is_wheel_tick = tick % 2 == 0
            start = clock()
            ekf.predict_imu(t, gyro, accel)
            predicted = clock()
            if is_wheel_tick:
                v = float(drive.wheel.v_forward[wheel_index])
                w = float(drive.wheel.yaw_rate[wheel_index])
                wheel_index += 1
                ekf.update_wheel_odometry(t, v, w)
                updated = clock()
                samples["wheel"].append(updated - predicted)
                samples["step"].append(updated - start)
                z = rng.normal(size=4)
                base_start = clock()
                baseline.predict()
                baseline.update(z)
                samples["baseline"].append(clock() - base_start)
            samples["predict"].append(predicted - start)
            if tick == drive.vo_frame_ticks[0]:
                ekf.mark_camera_frame(t)
            elif tick in vo_by_tick:
                s = vo_by_tick[tick]
                vo_start = clock()
                ekf.update_visual_odometry(s.t, s.R, s.t_vec, s.cov, s.t_prev)
                samples["vo"].append(clock() - vo_start)
            if tick % 10 == 0:
                gravity_start = clock()
                ekf.update_attitude_from_accel(t)
                samples["gravity"].append(clock() - gravity_start)
    return {name: _median_us(values) for name, values in samples.items()}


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
    args = parser.parse_args()

    start = time.perf_counter()
    import filterpy.kalman  # noqa: F401  (import cost is part of the picture)

    print(f"import filterpy.kalman: {time.perf_counter() - start:.2f} s (the rover filter does not import it)")

    timing_drive = simulate_drive(SimConfig(distance_m=20.0), np.random.default_rng(100))
    medians = time_filter_steps(timing_drive, args.timing_repeats)
    step, baseline = medians["step"], medians["baseline"]
    print("\nFilter step time (median over all calls, µs)")
    print(f"  predict_imu                       {medians['predict']:7.1f}")
    print(f"  update_wheel_odometry             {medians['wheel']:7.1f}")
    print(f"  step = predict + wheel update     {step:7.1f}   (target <= 100: {'met' if step <= 100 else 'NOT met'})")
    print(f"  update_visual_odometry            {medians['vo']:7.1f}")
    print(f"  update_attitude_from_accel        {medians['gravity']:7.1f}")
    print(f"  baseline filterpy KF 22x4 predict+update {baseline:7.1f}")
    print(f"  ratio step / baseline             {step / baseline:7.2f}")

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

"""A crashed localiser resumes from its last good snapshot (estimate, covariance, queued measurements), not
from the start pose: through the harness on a simulated drive, and on a whole `flat` scenario run."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from components.frames import body_from_camera
from components.localisation import euler_from_quat
from components.localisation.component import Localiser, LocaliserSnapshot
from components.localisation.simulate import SimConfig, SimulatedDrive, ekf_params_for, simulate_drive
from fsw.cli import main
from fsw.msgs.foxglove import Time
from fsw.msgs.nav import VisualMotion
from fsw.msgs.vehicle import ImuSample, SteeringAngles, WheelEncoders
from fsw.scheduler import RestartPolicy
from fsw.testing import ComponentHarness

NS = 1_000_000_000
RATE_HZ = 50
REPO = Path(__file__).resolve().parents[2]
NOISE = ("gravity_m_s2", "gyro_noise_density", "gyro_bias_random_walk", "accel_noise_density",
         "accel_bias_random_walk", "initial_gyro_bias_sigma", "initial_accel_bias_sigma", "wheel_speed_noise",
         "wheel_yaw_rate_noise")


@pytest.fixture(scope="module")
def drive() -> SimulatedDrive:
    """12 m at 0.2 m/s (about a minute) with the simulator's NavCam as the VO camera."""
    config = SimConfig(distance_m=12.0, wheelbase_m=1.3, vo_rate_hz=10,
                       camera_to_body_rotation=tuple(tuple(float(v) for v in row)
                                                     for row in body_from_camera(math.radians(25.0))),
                       camera_position_body=(0.0, 0.075, 2.0))
    return simulate_drive(config, np.random.default_rng(5))


def harness(drive: SimulatedDrive) -> ComponentHarness:
    truth = drive.truth
    _, _, yaw = euler_from_quat(truth.quaternion[0])
    matched = ekf_params_for(drive.config)
    params = {"start": [float(truth.position[0, 0]), float(truth.position[0, 1]), math.degrees(yaw)],
              "start_z_m": float(truth.position[0, 2]), "align_samples": 1,
              "ekf": {name: float(getattr(matched, name)) for name in NOISE}}
    return ComponentHarness(Localiser, params=params, rate_hz=RATE_HZ, name="loc", allow_fault_injection=True,
                            restart=RestartPolicy("on_failure", max_restarts=3, delay_s=1.0))


Action = Callable[[ComponentHarness], None]


def replay(drive: SimulatedDrive, h: ComponentHarness, actions: dict[int, Action] | None = None) -> None:
    """Feed the drive as the simulator would (IMU 100 Hz, wheels 50 Hz, VO 40 ms late); `actions` maps a
    step number to what is done to the harness just before it (inject a fault, restart)."""
    imu, wheel = drive.imu, drive.wheel
    imu_i = wheel_i = vo_i = 0
    for n in range(int(drive.truth.t[-1] * RATE_HZ)):
        now = n / RATE_HZ + 1e-9
        while imu_i < imu.t.size and imu.t[imu_i] <= now:
            h.send("imu", ImuSample(gyro=_triple(imu.gyro[imu_i]), accel=_triple(imu.accel[imu_i])),
                   stamp_ns=round(float(imu.t[imu_i]) * NS))
            imu_i += 1
        while wheel_i < wheel.t.size and wheel.t[wheel_i] <= now:
            stamp = round(float(wheel.t[wheel_i]) * NS)
            h.send("wheels", WheelEncoders(positions_rad=[0.0] * 6,
                                           speeds_rad_s=[float(s) for s in wheel.wheel_speeds[wheel_i]]),
                   stamp_ns=stamp)
            h.send("steering", SteeringAngles(angles_rad=[float(a) for a in wheel.steering[wheel_i]]),
                   stamp_ns=stamp)
            wheel_i += 1
        while vo_i < len(drive.vo) and drive.vo[vo_i].t + 0.04 <= now:
            s = drive.vo[vo_i]
            h.send("vo", VisualMotion(timestamp=Time.from_ns(round(s.t * NS)), ok=True,
                                      prev_stamp_ns=round(s.t_prev * NS), R=[float(v) for v in s.R.ravel()],
                                      t=_triple(s.t_vec), cov=[float(v) for v in s.cov.ravel()],
                                      camera="navcam_left"))
            vo_i += 1
        if actions and n in actions:
            actions[n](h)
        h.step()


def final_error(h: ComponentHarness, drive: SimulatedDrive) -> float:
    pose = h.last("pose")
    k = min(round(pose.timestamp.to_ns() / NS * drive.config.imu_rate_hz), drive.truth.t.size - 1)
    p = pose.pose.position
    return math.hypot(p.x - drive.truth.position[k, 0], p.y - drive.truth.position[k, 1])


def _triple(values: np.ndarray) -> tuple[float, float, float]:
    return float(values[0]), float(values[1]), float(values[2])


CRASH: dict[int, Action] = {1500: lambda h: h.inject("crash"), 1510: lambda h: h.inject("clear")}
"""A crash at 30 s (6 m into the drive), cleared before the 1 s restart delay ends."""


@pytest.fixture(scope="module")
def runs(drive: SimulatedDrive) -> tuple[ComponentHarness, ComponentHarness]:
    nominal, crashed = harness(drive), harness(drive)
    replay(drive, nominal)
    replay(drive, crashed, CRASH)
    return nominal, crashed


def test_a_crashed_localiser_resumes_from_its_last_good_state(runs, drive: SimulatedDrive) -> None:
    nominal, crashed = runs
    assert crashed.runner.restarts == 1 and str(crashed.runner.state) == "OK"
    (resumed,) = crashed.events("component_resumed")
    assert resumed.args["snapshot_t"] == pytest.approx(29.98)
    assert not crashed.events("loc_initialised")[1:], "a restart must not start the filter again"
    # Its queues held the second it was down, so it fused the same measurements in the same order:
    # the estimate and covariance it ends with are the uninterrupted run's.
    end, end_nominal = crashed.last("state"), nominal.last("state")
    assert end.header.stamp_ns == end_nominal.header.stamp_ns
    assert np.allclose(end.position, end_nominal.position, rtol=0.0, atol=1e-9)
    assert np.allclose(end.covariance, end_nominal.covariance, rtol=1e-9, atol=1e-15)
    assert final_error(crashed, drive) == pytest.approx(final_error(nominal, drive), abs=1e-9)
    # The path length is summed step by step: over the second it was down it counts one chord (5 mm short).
    assert crashed.telemetry("distance_m")[-1] == pytest.approx(nominal.telemetry("distance_m")[-1], abs=0.01)
    # Down from 30.0 to 31.0 s: no pose while FAILED, then the pose goes on from where it was.
    stamps = [p.header.stamp_ns for p in crashed.outputs("pose")]
    assert 30 * NS not in stamps and 31 * NS in stamps
    before = next(p for p in crashed.outputs("pose") if p.header.stamp_ns == 29_980_000_000)
    after = next(p for p in crashed.outputs("pose") if p.header.stamp_ns == 31 * NS)
    assert math.dist((before.pose.position.x, before.pose.position.y),
                     (after.pose.position.x, after.pose.position.y)) < 0.25  # 1 s at 0.2 m/s


def test_a_cold_restart_starts_again_from_the_start_pose(runs, drive: SimulatedDrive) -> None:
    """What every restart did before snapshots (and what the ground's RESTART does): the filter starts
    again at `start`, metres from the rover. Measured: final error 6.18 m cold; warm, 0.176 m, the
    uninterrupted run's."""
    _, warm = runs
    cold = harness(drive)
    cold.runner.policy = replace(cold.runner.policy, max_restarts=0)
    replay(drive, cold, {**CRASH, 1550: lambda h: h.restart(warm=False)})
    assert len(cold.events("loc_initialised")) == 2 and not cold.events("component_resumed")
    assert final_error(cold, drive) > 3.0 and final_error(warm, drive) < 0.5


def test_the_snapshot_is_a_read_only_copy_that_later_steps_do_not_change(runs) -> None:
    _, crashed = runs
    snap = crashed.snapshot
    assert isinstance(snap, LocaliserSnapshot) and snap.filter is not None
    kept = snap.filter.covariance.copy()
    with pytest.raises(ValueError, match="read-only"):
        snap.filter.covariance[0, 0] = 1.0
    crashed.step(5)
    assert np.array_equal(snap.filter.covariance, kept) and crashed.snapshot is not snap


def test_a_snapshot_that_is_not_finite_is_refused_and_the_restart_is_from_scratch(runs) -> None:
    _, crashed = runs
    snap = crashed.snapshot
    x = snap.filter.x.copy()
    x[0] = math.nan
    bad = replace(snap.filter, x=x)
    fresh = Localiser("loc", crashed.params)
    with pytest.raises(ValueError, match="not finite"):
        fresh.restore(LocaliserSnapshot(**{**{f: getattr(snap, f) for f in snap.__struct_fields__}, "filter": bad}))
    with pytest.raises(ValueError, match="expected a LocaliserSnapshot"):
        fresh.restore(crashed.params)


@pytest.mark.slow
def test_flat_scenario_with_loc_crashed_mid_drive_ends_as_close_as_without(tmp_path: Path) -> None:
    """`fsw run --scenario flat` with `loc` crashed at 3 s (0.4 m into the drive): FDIR stops the rover
    (a navigation component failed) and loc resumes from its snapshot. Measured: final error 0.0035 m
    (0.69 % of 0.51 m) against 0.0027 m (0.30 % of 0.90 m) without the crash; restarted from the origin,
    as before, the error was the distance driven (106 %)."""
    flat = (REPO / "hil_sim/scenarios/flat.toml").read_text()
    crash = tmp_path / "loc_crash.toml"
    flat = flat.replace('deployment = "sil"', 'deployment = "sil_test"')
    crash.write_text(flat + '\n[[faults]]\nkind = "component_crash"\ntarget = "loc"\nstart_s = 3.0\nend_s = 3.5\n')
    summaries = {}
    nominal_file = tmp_path / "flat_test.toml"
    nominal_file.write_text(flat)
    for name, scenario in (("nominal", nominal_file), ("crash", crash)):
        main(["run", "--scenario", str(scenario), "--duration", "8", "--out", str(tmp_path / name), "--no-progress"])
        summaries[name] = json.loads((tmp_path / name / "summary.json").read_text())
    nominal, crashed = summaries["nominal"], summaries["crash"]
    assert crashed["components"]["loc"]["restarts"] == 1 and crashed["components"]["loc"]["state"] == "OK"
    assert crashed["distance_m"] > 0.3
    assert crashed["final_position_error_m"] < nominal["final_position_error_m"] + 0.01
    assert crashed["position_error_pct"] < 2.0
    assert crashed["max_position_error_m"] < 0.02

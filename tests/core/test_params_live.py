"""Parameters are live: a SET_PARAM that answers OK acts from the next step, in every registered component;
one that cannot act until the component is rebuilt is declared restart-only and refused as such.

The main check runs each registered component type three times from the same inputs: built with the
old value and changed by `fsw.SET_PARAM`, built with the new value, and built with the old value and
left alone. What the component does in the step of the command (an output or telemetry it derives from
the parameter) must equal the second run and differ from the third.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import msgspec
import numpy as np
import pytest

from fsw.examples import Counter, Sample
from fsw.msgs.core import CommandResponse, CommandStatus
from fsw.msgs.foxglove import Pose, PoseInFrame, Quaternion, Vector3
from fsw.msgs.nav import FlowSummary, NavState
from fsw.msgs.sensors import CameraCalibration, Image
from fsw.msgs.vehicle import ImuSample, LocomotionCommand, SteeringAngles, WheelEncoders
from fsw.params import (
    RESTART_ONLY,
    ParameterError,
    Params,
    RestartOnlyParameter,
    allowed_range,
    load_params,
    restart_only_fields,
    update_params,
)
from fsw.registry import BUILTIN_COMPONENTS, resolve
from fsw.scheduler import RestartPolicy
from fsw.testing import ComponentHarness

Feed = Callable[[ComponentHarness], None]
Observe = Callable[[ComponentHarness], Any]

SMALL_WORLD = """
[scenario]
name = "params_live"
time_limit_s = 60.0
[world]
seed = 3
[world.terrain]
size_x_m = 12.0
center_x_m = 4.0
size_y_m = 12.0
relief_amplitude_m = 0.05
ridge_amplitude_m = 0.0
rock_abundance_k = 0.005
detail_size_px = 64
[goal]
x = 6.0
y = 0.0
"""


def _nothing(h: ComponentHarness) -> None:
    """No inputs."""


@dataclass(frozen=True)
class Probe:
    """How to see one parameter act: base parameters, what to feed before every step, the change, and
    what to look at after the step of the command."""

    name: str
    value: Any
    observe: Observe
    params: Callable[[Path], dict[str, Any]] = lambda _: {}
    feed: Feed = _nothing
    warm_ticks: int = 3
    rate_hz: float = 10.0
    owner: str = ""
    """Set for a component another helper owns, while it still keeps a stale copy of its parameters."""


def _now_ns(h: ComponentHarness) -> int:
    return h.scheduler.tick * h.scheduler.base_period_ns


def _last_step_ns(h: ComponentHarness) -> int:
    return (h.scheduler.tick - 1) * h.scheduler.base_period_ns


def _emitted_in_last_step(h: ComponentHarness, port: str) -> int:
    return sum(1 for m in h.outputs(port) if m.header.stamp_ns == _last_step_ns(h))


def _texture(seed: int, shape: tuple[int, int]) -> np.ndarray:
    """A smooth seeded uint8 texture with corners to track."""
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, size=(shape[0] // 4 + 1, shape[1] // 4 + 1)).astype(np.float64)
    fine = np.kron(coarse, np.ones((4, 4)))[: shape[0], : shape[1]]
    return np.clip(fine + rng.normal(0.0, 6.0, shape), 0, 255).astype(np.uint8)


TEXTURE = _texture(7, (160, 200))


def _image(h: ComponentHarness, shape: tuple[int, int] = (96, 128), *, shift: int | None = None) -> Image:
    """A textured mono8 frame that moves one pixel per tick (so it is never frozen)."""
    rows, cols = shape
    dx = h.scheduler.tick if shift is None else shift
    data = np.ascontiguousarray(TEXTURE[:rows, dx % 40: dx % 40 + cols])
    return Image(width=cols, height=rows, data=data, frame_index=h.scheduler.tick + 1)


def _pose_east(x: float = 0.0, y: float = 0.0) -> PoseInFrame:
    return PoseInFrame(pose=Pose(position=Vector3(x, y, 0.0), orientation=Quaternion(0.0, 0.0, 0.0, 1.0)))


def _nav_state() -> NavState:
    return NavState(position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0), orientation=(0.0, 0.0, 0.0, 1.0),
                    dim=0, covariance=[], position_cov_xy=(0.0, 0.0, 0.0, 0.0))


def _calibration(width: int, height: int, focal: float = 60.0) -> CameraCalibration:
    return CameraCalibration(width=width, height=height,
                             K=[focal, 0.0, width / 2.0, 0.0, focal, height / 2.0, 0.0, 0.0, 1.0],
                             P=[focal, 0.0, width / 2.0, 0.0, 0.0, focal, height / 2.0, 0.0, 0.0, 0.0, 1.0, 0.0])


def _rover_at_rest(h: ComponentHarness) -> None:
    """IMU turning at 0.1 rad/s while the wheels stand still (and steering straight)."""
    h.send("imu", ImuSample(gyro=(0.0, 0.0, 0.1), accel=(0.0, 0.0, 3.721)))
    h.send("steering", SteeringAngles(angles_rad=[0.0] * 6))
    h.send("wheels", WheelEncoders(positions_rad=[0.0] * 6, speeds_rad_s=[0.0] * 6))


def _camera_pair(h: ComponentHarness) -> None:
    """Dim, flat frames (mean 20 DN, little contrast) on both cameras, different every tick."""
    rng = np.random.default_rng(h.scheduler.tick)
    for port in ("left", "right"):
        data = rng.integers(19, 22, size=(32, 32), dtype=np.uint8)
        h.send(port, Image(width=32, height=32, data=data))


def _stereo_pair(h: ComponentHarness) -> None:
    left, right = _image(h), _image(h, shift=h.scheduler.tick + 4)
    h.send("left", left)
    h.send("right", right)


def _tracker_inputs(h: ComponentHarness) -> None:
    h.send("calibration", _calibration(128, 96))
    h.send("nav_state", _nav_state())
    h.send("image", _image(h))


def _flow_and_drive(h: ComponentHarness) -> None:
    h.send("cmd", LocomotionCommand(mode="drive", speed_m_s=0.1))
    h.send("flow", FlowSummary(width=128, height=128, valid_fraction=0.6, mean_flow=(0.0, 0.0), divergence=0.0,
                               ttc_frames=30.0, ttc_s=3.0))


def _small_world(tmp: Path) -> dict[str, Any]:
    path = tmp / "params_live_world.toml"
    path.write_text(SMALL_WORLD)
    return {"scenario": str(path), "navcam_rate_hz": 0.0}


def _last_increment(h: ComponentHarness) -> float:
    values = [m.value for m in h.outputs("count")]
    return round(values[-1] - values[-2], 9)


PROBES: dict[str, Probe] = {
    "example.counter": Probe("increment", 3.0, _last_increment),
    "example.threshold": Probe("limit", 5.0, lambda h: h.telemetry("over")[-1],
                               feed=lambda h: h.send("sample", Sample(value=9.0))),
    "example.image_source": Probe("width", 32, lambda h: h.last("image").data.shape),
    "fdir.imu_monitor": Probe("yaw_abs_tol_rad_s", 0.06, lambda h: round(h.telemetry("yaw_inconsistency")[-1], 9),
                              params=lambda _: {"min_imu_samples": 1, "min_wheel_samples": 1}, feed=_rover_at_rest),
    "camera.monitor": Probe("black_mean_dn", 30.0, lambda h: h.telemetry("left_ok")[-1], feed=_camera_pair),
    "can.gateway": Probe("silence_timeout_s", 60.0, lambda h: h.telemetry("bus_ok")[-1], warm_ticks=10,
                         params=lambda _: {"channel": "params-live-probe", "silence_timeout_s": 0.5}),
    "sim.world": Probe("time_limit_s", 0.35, lambda h: h.last("mission").outcome, params=_small_world),
    "open_loop": Probe("speed_m_s", 0.1, lambda h: h.last("cmd").speed_m_s,
                       params=lambda _: {"waypoints": [[10.0, 0.0]], "start_delay_s": 0.0}),
    "loc": Probe("publish_tf", False, lambda h: _emitted_in_last_step(h, "tf"), rate_hz=50.0, warm_ticks=5,
                 params=lambda _: {"align_samples": 1, "state_rate_hz": 50.0}, feed=_rover_at_rest),
    "optical_flow": Probe("max_landmarks", 5, lambda h: h.last("summary").n_landmarks,
                          feed=lambda h: h.send("left", _image(h))),
    "vo": Probe("min_interval_s", 10.0, lambda h: _emitted_in_last_step(h, "motion"), feed=_stereo_pair),
    "tracker": Probe("target_xy", [-8.0, 0.0], lambda h: round(h.last("target").range_m, 6),
                     params=lambda _: {"target_xy": [-5.0, 0.0]}, feed=_tracker_inputs),
    "guidance": Probe("speed_m_s", 0.05, lambda h: h.last("cmd").speed_m_s,
                      params=lambda _: {"goal": [10.0, 0.0, 0.3]}, feed=lambda h: h.send("pose", _pose_east())),
    "modes": Probe("goal", [5.0, 0.0, 0.5], lambda h: h.last("functions").goal,
                   params=lambda _: {"functions_period_s": 0.05}),
    "safeguard": Probe("ttc_stop_s", 2.0, lambda h: h.last("avoidance").stop,
                       params=lambda _: {"ttc_min_closing": 0.0}, feed=_flow_and_drive),
    "stereo_hazards": Probe("resolution_m", 0.4, lambda h: h.last("hazards").resolution_m, feed=_stereo_pair),
}

NO_LIVE_PARAMETERS = {
    "example.integrator": "has no parameters",
    "fdir.manager": "every parameter is restart-only (the engine and its latched responses are built from them)",
}


def _harness(type_name: str, probe: Probe, tmp: Path, **changed: Any) -> ComponentHarness:
    return ComponentHarness(resolve(type_name), params={**probe.params(tmp), **changed}, rate_hz=probe.rate_hz)


def _run(type_name: str, probe: Probe, tmp: Path, *, built: dict[str, Any], live: bool) -> Any:
    """Warm up, then one step: the step of SET_PARAM (live) or of a no-op command; what it showed."""
    h = _harness(type_name, probe, tmp, **built)
    try:
        for _ in range(probe.warm_ticks):
            probe.feed(h)
            h.step()
        probe.feed(h)
        if live:
            response = h.command("fsw.SET_PARAM", component="uut", name=probe.name, value=probe.value)
            assert response.status == "OK", response.message
        else:
            assert h.command("fsw.NOOP").status == "OK"
        return probe.observe(h)
    finally:
        close = getattr(h.component, "close", None)
        if callable(close):
            close()


def _cases() -> list[Any]:
    """Every probed type; one whose owner has not made its parameters live yet is a strict xfail."""
    return [pytest.param(name, marks=pytest.mark.xfail(strict=True, reason=f"owned by {probe.owner}"))
            if probe.owner else name for name, probe in sorted(PROBES.items())]


def test_every_registered_component_type_has_a_probe() -> None:
    assert set(PROBES) | set(NO_LIVE_PARAMETERS) == set(BUILTIN_COMPONENTS)
    assert not set(PROBES) & set(NO_LIVE_PARAMETERS)


@pytest.mark.parametrize("type_name", _cases())
def test_set_param_acts_from_the_next_step_as_if_built_with_it(type_name: str, tmp_path: Path) -> None:
    probe = PROBES[type_name]
    assert probe.name not in restart_only_fields(resolve(type_name).params_type)
    changed_live = _run(type_name, probe, tmp_path, built={}, live=True)
    built_with_it = _run(type_name, probe, tmp_path, built={probe.name: probe.value}, live=False)
    unchanged = _run(type_name, probe, tmp_path, built={}, live=False)
    assert changed_live == built_with_it
    assert changed_live != unchanged


@pytest.mark.parametrize("type_name", _cases())
def test_no_component_keeps_a_copy_of_its_parameters(type_name: str, tmp_path: Path) -> None:
    """After a SET_PARAM, the only parameter set a component holds is the one in force."""
    probe = PROBES[type_name]
    h = _harness(type_name, probe, tmp_path)
    try:
        probe.feed(h)
        assert h.command("fsw.SET_PARAM", component="uut", name=probe.name, value=probe.value).status == "OK"
        component = h.component
        stale = [name for name, value in vars(component).items()
                 if isinstance(value, Params) and value is not component.params]
        assert stale == []
    finally:
        close = getattr(h.component, "close", None)
        if callable(close):
            close()


@pytest.mark.parametrize("type_name", sorted(NO_LIVE_PARAMETERS))
def test_components_without_live_parameters_refuse_every_set_param(type_name: str) -> None:
    cls = resolve(type_name)
    fields = set(cls.params_type.__struct_fields__)
    assert restart_only_fields(cls.params_type) == fields
    h = ComponentHarness(cls)
    before = h.command("fsw.GET_PARAMS", component="uut").message
    for name in sorted(fields) or ["anything"]:
        response = h.command("fsw.SET_PARAM", component="uut", name=name, value="x")
        assert response.status == "VALIDATION_ERROR"
        assert ("restart-only" if fields else "unknown parameter") in response.message
    assert h.command("fsw.GET_PARAMS", component="uut").message == before


# -- restart-only parameters --------------------------------------------------------------------------


class _Buffered(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    size: Annotated[int, msgspec.Meta(ge=1, le=64), RESTART_ONLY] = 8
    table: Annotated[str, RESTART_ONLY] | None = None
    gain: Annotated[float, msgspec.Meta(ge=0.0, le=2.0)] = 1.0


def test_restart_only_merges_with_the_range_of_the_same_field() -> None:
    assert restart_only_fields(_Buffered) == {"size", "table"}
    assert restart_only_fields(Params) == frozenset()
    assert load_params("uut", _Buffered, {"size": 64}).size == 64
    with pytest.raises(ParameterError, match=r"parameter 'size'.*<= 64"):
        load_params("uut", _Buffered, {"size": 65})
    assert allowed_range(_Buffered, "size") == "int >= 1 and <= 64"


def test_update_params_refuses_a_restart_only_field_and_keeps_the_others_live() -> None:
    current = load_params("uut", _Buffered, {})
    with pytest.raises(RestartOnlyParameter, match=r"component 'uut': parameter 'size': restart-only"):
        update_params("uut", current, "size", 16)
    assert update_params("uut", current, "gain", 2.0).gain == 2.0


def test_restart_only_fields_of_a_non_struct_is_an_error() -> None:
    with pytest.raises(ValueError, match="not a parameter set"):
        restart_only_fields(int)


@pytest.mark.parametrize(("type_name", "fields"), [
    ("fdir.manager", {"table", "limits", "states"}),
    ("safeguard", {"map_resolution_m", "map_size_m"}),
    ("open_loop", {"start"}),
    ("can.gateway", {"role"}),
])
def test_restart_only_parameters_are_declared(type_name: str, fields: set[str]) -> None:
    assert restart_only_fields(resolve(type_name).params_type) == fields


def _set(h: ComponentHarness, name: str, value: Any) -> CommandResponse:
    return h.command("fsw.SET_PARAM", component="uut", name=name, value=value)


def test_set_param_of_a_restart_only_field_is_refused_and_nothing_changes() -> None:
    h = ComponentHarness(resolve("open_loop"), params={"waypoints": [[10.0, 0.0]], "start_delay_s": 0.0})
    h.step(2)
    before = h.command("fsw.GET_PARAMS", component="uut").message
    response = _set(h, "start", [5.0, 5.0, 90.0])
    assert response.status == "VALIDATION_ERROR"
    assert "restart-only" in response.message and "not changed" in response.message
    assert h.command("fsw.GET_PARAMS", component="uut").message == before
    assert h.last("pose").pose.position.x < 1.0


# -- a value the component cannot apply ----------------------------------------------------------------


def test_a_value_the_component_cannot_apply_is_refused_and_the_old_one_stays() -> None:
    h = ComponentHarness(resolve("safeguard"), params={"ttc_min_closing": 0.0})
    response = _set(h, "arc_count", 14)
    assert response.status == "VALIDATION_ERROR"
    assert "arc_count" in response.message and "odd" in response.message and "not changed" in response.message
    assert '"arc_count":15' in h.command("fsw.GET_PARAMS", component="uut").message
    assert _set(h, "arc_count", 21).status == "OK"
    assert len(h.component.fan) == 21  # type: ignore[attr-defined]


def test_guidance_turn_hysteresis_is_checked_at_set_param_as_at_load() -> None:
    h = ComponentHarness(resolve("guidance"))
    response = _set(h, "turn_exit_deg", 60.0)
    assert response.status == "VALIDATION_ERROR" and "must not exceed turn_enter_deg" in response.message
    with pytest.raises(ParameterError, match="turn_exit_deg"):
        load_params("guidance", resolve("guidance").params_type, {"turn_exit_deg": 60.0})


# -- per component: what is derived from the parameters follows them ----------------------------------


def _guidance(**params: Any) -> ComponentHarness:
    return ComponentHarness(resolve("guidance"), params=params)


def test_guidance_curvature_limit_acts_on_the_path_being_followed() -> None:
    h = _guidance(goal=[10.0, 0.0, 0.3], lookahead_m=2.0)
    for _ in range(3):
        h.send("pose", _pose_east(0.0, 1.0))
        h.step()
    assert h.last("cmd").curvature_1_m < -0.08
    h.send("pose", _pose_east(0.0, 1.0))
    assert _set(h, "max_curvature", 0.05).status == "OK"
    assert h.last("cmd").curvature_1_m == pytest.approx(-0.05)


def test_guidance_new_goal_by_parameter_restarts_the_path() -> None:
    h = _guidance(goal=[10.0, 0.0, 0.3])
    for _ in range(3):
        h.send("pose", _pose_east())
        h.step()
    assert h.telemetry("distance_to_goal_m")[-1] == pytest.approx(10.0)
    h.send("pose", _pose_east())
    assert _set(h, "goal", [0.0, 6.0, 0.3]).status == "OK"
    assert h.telemetry("distance_to_goal_m")[-1] == pytest.approx(6.0)
    assert h.last("cmd").mode == "point_turn" and h.last("cmd").turn_rate_rad_s > 0
    assert h.events("guidance_reset")


def test_tracker_settings_restart_the_track() -> None:
    h = ComponentHarness(resolve("tracker"), params={"target_xy": [-5.0, 0.0]})
    _tracker_inputs(h)
    h.step()
    assert _set(h, "tracker", {"max_occluded_frames": 3}).status == "OK"
    assert h.component.tracker_settings.max_occluded_frames == 3  # type: ignore[attr-defined]
    assert [e.message for e in h.events("target_track_restarted")] == ["track restarts: tracker settings changed"]
    assert _set(h, "visual_range_weight", 0.2).status == "OK"
    assert len(h.events("target_track_restarted")) == 1


def test_vo_tuning_and_success_window_follow_the_parameters() -> None:
    h = ComponentHarness(resolve("vo"))
    for _ in range(4):
        _stereo_pair(h)
        h.step()
    assert _set(h, "vo", {"min_features": 12}).status == "OK"
    assert h.component.vo.min_features == 12  # type: ignore[attr-defined]
    assert _set(h, "success_window", 2).status == "OK"
    _stereo_pair(h)
    h.step()
    assert h.component.outcomes.maxlen == 2  # type: ignore[attr-defined]
    assert len(h.component.outcomes) == 2  # type: ignore[attr-defined]


def test_open_loop_new_waypoints_are_driven_from_the_first() -> None:
    h = ComponentHarness(resolve("open_loop"), params={"waypoints": [[10.0, 0.0]], "start_delay_s": 0.0})
    h.step(3)
    assert h.last("cmd").mode == "drive"
    assert _set(h, "waypoints", [[0.0, 10.0]]).status == "OK"
    assert h.last("cmd").mode == "point_turn" and h.last("cmd").turn_rate_rad_s > 0
    assert h.telemetry("leg")[-1] == 0


def test_safeguard_time_to_contact_settings_keep_the_frames_seen() -> None:
    h = ComponentHarness(resolve("safeguard"), params={"ttc_min_closing": 0.0, "ttc_confirm_frames": 2})
    for _ in range(3):
        _flow_and_drive(h)
        h.step()
    assert h.last("avoidance").stop
    _flow_and_drive(h)
    assert _set(h, "ttc_confirm_frames", 3).status == "OK"
    assert h.component.ttc.confirm_frames == 3  # type: ignore[attr-defined]
    assert h.last("avoidance").stop


def test_can_gateway_reopens_on_a_new_channel_and_keeps_the_old_bus_when_it_cannot() -> None:
    import can

    h = ComponentHarness(resolve("can.gateway"), params={"channel": "params-live-a", "heartbeat_period_s": 0.1})
    listener = can.Bus(interface="virtual", channel="params-live-b")
    try:
        h.step()
        assert _set(h, "channel", "params-live-b").status == "OK"
        assert listener.recv(timeout=0.0) is not None
        refused = _set(h, "interface", "udp_multicast")
        assert refused.status == "VALIDATION_ERROR" and "multicast group address" in refused.message
        assert h.component.can_bus is not None  # type: ignore[attr-defined]
        assert '"interface":"virtual"' in h.command("fsw.GET_PARAMS", component="uut").message
        while listener.recv(timeout=0.0) is not None:
            pass
        h.step()
        assert listener.recv(timeout=0.0) is not None
        role = _set(h, "role", "hardware")
        assert role.status == "VALIDATION_ERROR" and "restart-only" in role.message
    finally:
        listener.shutdown()
        h.component.close()  # type: ignore[attr-defined]


def test_imu_monitor_geometry_follows_the_parameters() -> None:
    h = ComponentHarness(resolve("fdir.imu_monitor"))
    assert _set(h, "track_m", 2.0).status == "OK"
    assert float(np.max(h.component.wheel_xy[:, 1])) == pytest.approx(1.0)  # type: ignore[attr-defined]
    assert math.isclose(h.component.checks.limits.window_s, 1.0)  # type: ignore[attr-defined]
    assert _set(h, "window_s", 2.0).status == "OK"
    assert h.component.checks.limits.window_s == 2.0  # type: ignore[attr-defined]


def test_a_value_set_by_set_param_survives_an_automatic_restart():
    """A restart rebuilds the component with the live parameters, not the deployment's: a SET_PARAM
    that answered OK is not silently undone by a crash."""
    h = ComponentHarness(Counter, params={"increment": 1.0}, allow_fault_injection=True,
                         restart=RestartPolicy("on_failure", max_restarts=2, delay_s=0.0))
    h.step(2)
    set_param = h.command("fsw.SET_PARAM", component=h.name, name="increment", value=3.0)
    assert set_param.status == CommandStatus.OK, set_param.message
    h.inject("crash")
    h.step(2)
    h.inject("clear")
    h.step(3)
    assert h.runner.restarts >= 1 and str(h.runner.state) == "OK"
    assert h.component.params.increment == 3.0
    assert json.loads(h.command("fsw.GET_PARAMS", component=h.name).message)["increment"] == 3.0

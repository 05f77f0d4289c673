"""Components found by name, imported only when a deployment uses them (as python-can's interfaces).

Only the composition root (deployment loader, CLI) resolves names; the names are plain strings here,
so this module imports no component, simulator or FDIR code. Third-party components register through
the `rover_fsw.components` entry point group, or a deployment names them as `module:Class`.
"""

from __future__ import annotations

import difflib
import functools
import importlib
from importlib.metadata import entry_points

from fsw.component import Component

BUILTIN_COMPONENTS: dict[str, str] = {
    "example.counter": "fsw.examples:Counter",
    "example.integrator": "fsw.examples:Integrator",
    "example.threshold": "fsw.examples:ThresholdMonitor",
    "example.image_source": "fsw.examples:ImageSource",
    "fdir.manager": "fdir.component:FdirManager",
    "fdir.imu_monitor": "fdir.imu_monitor:ImuConsistencyMonitor",
    "camera.monitor": "components.camera.component:CameraMonitor",
    "can.gateway": "bus.can.gateway:CanGateway",
    "sim.world": "hil_sim.simulator:Simulator",
    "open_loop": "components.open_loop.component:OpenLoopDriver",
    "loc": "components.localisation.component:Localiser",
    "optical_flow": "components.optical_flow.component:OpticalFlow",
    "vo": "components.visual_odometry.component:VisualOdometry",
    "tracker": "components.tracker.component:TargetTracking",
    "guidance": "components.guidance.component:Guidance",
    "modes": "components.modes.component:ModeManager",
    "safeguard": "components.safeguard.component:Safeguard",
    "stereo_hazards": "components.safeguard.stereo_component:StereoHazards",
}


class UnknownComponentType(ValueError):
    """The deployment names a component type nobody registered."""


@functools.cache
def _plugin_types() -> tuple[tuple[str, str], ...]:
    """The `rover_fsw.components` entry points, read once per process (reading the installed
    distributions' metadata costs milliseconds, and every deployment load resolves each component)."""
    return tuple((ep.name, ep.value) for ep in entry_points(group="rover_fsw.components"))


def known_types() -> dict[str, str]:
    """Every registered component type name -> `module:Class`."""
    found = dict(BUILTIN_COMPONENTS)
    for name, value in _plugin_types():
        found.setdefault(name, value)
    return found


def register(type_name: str, target: str) -> None:
    """Register a component type at run time (tests, plugins)."""
    BUILTIN_COMPONENTS[type_name] = target


def resolve(type_name: str) -> type[Component]:
    """The component class registered as `type_name` (or given directly as `module:Class`)."""
    known = known_types()
    target = known.get(type_name) or (type_name if ":" in type_name else None)
    if target is None:
        near = difflib.get_close_matches(type_name, known, n=3)
        hint = f"nearest: {', '.join(near)}; " if near else ""
        raise UnknownComponentType(f"unknown component type {type_name!r} ({hint}known: {', '.join(sorted(known))})")
    module_name, _, attr = target.partition(":")
    try:
        cls = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise UnknownComponentType(f"component type {type_name!r} -> {target}: {exc}") from exc
    if not (isinstance(cls, type) and issubclass(cls, Component)):
        raise UnknownComponentType(f"component type {type_name!r} -> {target} is not a Component")
    return cls

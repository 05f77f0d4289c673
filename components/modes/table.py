"""The operation modes of the seed paper's Table 1 and what each needs before it may start.

| mode | data acquisition | localisation | map building | target tracking | path planning | locomotion |
| direct_control | x | x | | | | x |
| safeguarded | x | x | | | x | x |
| science_target_reaching | x | x | x | x | x | x |
| long_range_traverse | x | x | x | | x | x |
"""

from __future__ import annotations

from typing import Literal

ModeName = Literal["direct_control", "safeguarded", "science_target_reaching", "long_range_traverse"]

ENVIRONMENT_DATA_ACQUISITION = "environment_data_acquisition"
LOCALISATION = "localisation"
NAVIGATION_MAP_BUILDING = "navigation_map_building"
TARGET_TRACKING = "target_tracking"
PATH_PLANNING = "path_planning"
LOCOMOTION_CONTROL = "locomotion_control"

FUNCTIONS = (ENVIRONMENT_DATA_ACQUISITION, LOCALISATION, NAVIGATION_MAP_BUILDING, TARGET_TRACKING, PATH_PLANNING,
             LOCOMOTION_CONTROL)

_BASE = (ENVIRONMENT_DATA_ACQUISITION, LOCALISATION)

MODE_FUNCTIONS: dict[str, tuple[str, ...]] = {
    "direct_control": (*_BASE, LOCOMOTION_CONTROL),
    "safeguarded": (*_BASE, PATH_PLANNING, LOCOMOTION_CONTROL),
    "science_target_reaching": (*_BASE, NAVIGATION_MAP_BUILDING, TARGET_TRACKING, PATH_PLANNING, LOCOMOTION_CONTROL),
    "long_range_traverse": (*_BASE, NAVIGATION_MAP_BUILDING, PATH_PLANNING, LOCOMOTION_CONTROL),
}

MODES = tuple(MODE_FUNCTIONS)


def functions_of(mode: str) -> list[str]:
    """The functionalities `mode` runs, in Table 1's column order."""
    if mode not in MODE_FUNCTIONS:
        raise ValueError(f"unknown operation mode {mode!r} (known: {', '.join(MODES)})")
    return list(MODE_FUNCTIONS[mode])


def precondition_failure(mode: str, *, has_goal: bool, has_target: bool, fdir_stop: str = "") -> str:
    """Why `mode` may not start now ("" when it may): science target reaching needs a designated target,
    long range traverse a goal, and no mode changes while FDIR holds the rover (`fdir_stop` names the
    response and its cause)."""
    if mode not in MODE_FUNCTIONS:
        return f"unknown operation mode {mode!r} (known: {', '.join(MODES)})"
    if fdir_stop:
        return f"precondition 'no FDIR stop' not met: FDIR holds the rover ({fdir_stop}); clear it first"
    if mode == "science_target_reaching" and not has_target:
        return ("precondition 'designated target' not met: science_target_reaching needs a target "
                "(modes.DESIGNATE_TARGET or parameter target)")
    if mode == "long_range_traverse" and not has_goal:
        return "precondition 'goal' not met: long_range_traverse needs a goal (modes.SET_GOAL or parameter goal)"
    return ""

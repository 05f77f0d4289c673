"""The mode manager's second message (a candidate for `fsw.msgs.mission`: other components read it)."""

from __future__ import annotations

from fsw.messages import Message
from fsw.msgs.foxglove import Time


class ModeFunctions(Message, frozen=True, kw_only=True):
    """Published on `/fsw/functions` with every `/fsw/mode` change and each `period_s`: which navigation
    functionalities the current mode runs (seed paper Table 1), and the operator's designations.

    `functions` ⊆ {environment_data_acquisition, localisation, navigation_map_building, target_tracking,
    path_planning, locomotion_control}; `goal` is (x, y, tolerance_m) and `target` (x, y) in the world
    frame, None when not designated.
    """

    timestamp: Time = Time()
    mode: str
    navigation: str = "stereo"
    functions: list[str] = []
    goal: tuple[float, float, float] | None = None
    target: tuple[float, float] | None = None

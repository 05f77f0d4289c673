"""Messages the safeguard publishes for guidance (candidates for `fsw.msgs.nav`: guidance reads them).

`Avoidance` (`/safeguard/avoidance`, every ctrl step): whether to stop, which way to lean and which
arcs ahead are clear. `NavigationMap` (`/safeguard/map`, about 1 Hz): the world-frame traversability
map built from the stereo hazard maps, for the long-range planner.
"""

from __future__ import annotations

import numpy as np

from fsw.messages import Message
from fsw.msgs.foxglove import Time


class Avoidance(Message, frozen=True, kw_only=True):
    """What the safeguard says about the way ahead.

    `stop`: stop now; `stop_source` "flow" (time to contact) or "stereo" (a hazard on the commanded arc:
    another clear arc may still be driven), `reason` in words;
    `steer_bias` -1..1, positive = steer left (away from the side with more flow or less free space);
    `arcs` are the candidate path curvatures (1/m, positive = left) evaluated on the map, `arc_free_m`
    how far (m, from the rover's front) each can be driven before a hazard, `clear_arcs` those free for
    at least `clear_distance_m`; all empty when there is no map. `min_ttc_s` is the time to contact from
    optical flow (inf when not approaching); `map_fresh` says a stereo hazard map arrived recently;
    `turn_clear` that no mapped hazard lies within the disc a point turn sweeps.
    """

    timestamp: Time = Time()
    stop: bool = False
    stop_source: str = ""
    reason: str = ""
    steer_bias: float = 0.0
    clear_arcs: list[float] = []
    arcs: list[float] = []
    arc_free_m: list[float] = []
    clear_distance_m: float = 0.0
    min_ttc_s: float = float("inf")
    hazard_ahead: bool = False
    map_fresh: bool = False
    turn_clear: bool = True


class NavigationMap(Message, frozen=True, kw_only=True):
    """World-frame traversability grid: `goodness_pct` uint8, 0 (impassable) .. 100 (clear), 255 unknown.

    Rows run along world x (east) from `origin_x_m`, columns along world y (north) from `origin_y_m`
    (the lower corner of cell (0, 0)); cell (i, j) is centred at origin + (i + 0.5, j + 0.5) resolution.
    """

    timestamp: Time = Time()
    frame_id: str = "world"
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    goodness_pct: np.ndarray

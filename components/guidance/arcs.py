"""Arc voting (MER GESTALT style): among the fan of arcs the safeguard judged, drive the clear one that
best serves the path.

Each arc has a free length (how far the rover's front can go along it before a hazard). The desired
curvature comes from pure pursuit. If it is itself clear with a margin (the fan arcs around it are),
it is kept; otherwise the clear arc nearest to it whose neighbours are clear too wins, ties going to
the side the steering bias favours.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


def free_length_at(curvature: float, arcs: Sequence[float], free_m: Sequence[float]) -> float:
    """Free length for any curvature inside the fan: the smaller of the two fan arcs around it (an
    arc between two clear arcs sweeps ground both of them covered); the end arc's beyond the fan."""
    if len(arcs) != len(free_m):
        raise ValueError(f"free_length_at: {len(arcs)} arcs but {len(free_m)} free lengths")
    if not arcs:
        return math.inf
    order = sorted(range(len(arcs)), key=lambda i: arcs[i])
    ks = [arcs[i] for i in order]
    fs = [free_m[i] for i in order]
    if curvature <= ks[0]:
        return fs[0]
    if curvature >= ks[-1]:
        return fs[-1]
    for i in range(len(ks) - 1):
        if ks[i] <= curvature <= ks[i + 1]:
            if math.isclose(curvature, ks[i], abs_tol=1e-9):
                return fs[i]
            if math.isclose(curvature, ks[i + 1], abs_tol=1e-9):
                return fs[i + 1]
            return min(fs[i], fs[i + 1])
    return fs[-1]


def select_arc(arcs: Sequence[float], free_m: Sequence[float], desired: float, *, required_m: float,
               steer_bias: float = 0.0, bias_weight: float = 0.1,
               allowed: Sequence[bool] | None = None, margin_arcs: int = 1) -> float | None:
    """The curvature to drive: `desired` if it is free for `required_m`, else the clear fan arc with
    the best vote (nearest to `desired`, nudged by `steer_bias` > 0 towards the left); None when no
    arc is clear. `margin_arcs` fan arcs on each side of the one driven must be clear too (the edge of
    an obstacle flickers between clear and blocked as the rover moves), unless that leaves nothing.
    `allowed` (optional, per arc) removes arcs that leave the corridor, unless no allowed arc is clear."""
    if len(arcs) != len(free_m):
        raise ValueError(f"select_arc: {len(arcs)} arcs but {len(free_m)} free lengths")
    if not math.isfinite(desired):
        raise ValueError(f"select_arc: desired curvature must be finite, got {desired}")
    if allowed is not None and len(allowed) != len(arcs):
        raise ValueError(f"select_arc: {len(arcs)} arcs but {len(allowed)} allowed flags")
    if margin_arcs < 0:
        raise ValueError(f"select_arc: margin_arcs must be >= 0, got {margin_arcs}")
    if not arcs:
        return desired
    order = sorted(range(len(arcs)), key=lambda i: arcs[i])
    ks = [arcs[i] for i in order]
    fs = [free_m[i] for i in order]
    ok = [allowed[i] for i in order] if allowed is not None else [True] * len(ks)
    spacing = (ks[-1] - ks[0]) / (len(ks) - 1) if len(ks) > 1 else 0.0
    probes = [desired + m * spacing for m in range(-margin_arcs, margin_arcs + 1)]
    if all(free_length_at(k, ks, fs) >= required_m for k in probes):
        return desired
    clear = [i for i in range(len(ks)) if fs[i] >= required_m]
    if any(ok[i] for i in clear):
        clear = [i for i in clear if ok[i]]
    if not clear:
        return None

    def roomy(i: int) -> bool:
        around = range(max(0, i - margin_arcs), min(len(ks), i + margin_arcs + 1))
        return all(fs[j] >= required_m for j in around)

    candidates = [i for i in clear if roomy(i)] or clear
    span = (ks[-1] - ks[0]) or 1.0

    def vote(i: int) -> float:
        return -abs(ks[i] - desired) / span + bias_weight * steer_bias * ks[i] / span

    return ks[max(candidates, key=vote)]

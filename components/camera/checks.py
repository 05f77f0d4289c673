"""Pure frame-health checks: black (no signal), frozen (the very same image again), missing (late)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FrameCheck:
    """Limits: a frame is black when its mean and spread are both below these grey levels."""

    black_mean_dn: float = 8.0
    black_std_dn: float = 3.0


@dataclass(frozen=True)
class FrameVerdict:
    black: bool
    frozen: bool
    mean_dn: float
    std_dn: float


def check_frame(data: np.ndarray, previous: np.ndarray | None, limits: FrameCheck) -> FrameVerdict:
    """Judge one frame against the previous one of the same camera.

    Frozen means bit-identical to the previous frame: a live sensor always has noise, so two equal
    frames mean a stuck pipeline (MER's "same image" check).
    """
    if data.size == 0:
        raise ValueError("camera frame is empty")
    sample = data[::4, ::4]
    mean = float(sample.mean())
    std = float(sample.std())
    black = mean < limits.black_mean_dn and std < limits.black_std_dn
    frozen = previous is not None and previous.shape == data.shape and bool(np.array_equal(previous, data))
    return FrameVerdict(black=black, frozen=frozen, mean_dn=mean, std_dn=std)

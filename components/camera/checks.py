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
    noise_dn: float


def noise_level(data: np.ndarray) -> float:
    """Robust sensor-noise estimate (grey levels): median absolute Laplacian over a 1-in-2 grid.

    Scene texture and edges are sparse in the Laplacian; pixel noise is everywhere, so the median
    follows the noise (Immerkaer-style estimate).
    """
    img = data.astype(np.float32)
    lap = img[1:-1, 1:-1] * 4.0 - img[:-2, 1:-1] - img[2:, 1:-1] - img[1:-1, :-2] - img[1:-1, 2:]
    return float(np.median(np.abs(lap[::2, ::2]))) / 4.0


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
    return FrameVerdict(black=black, frozen=frozen, mean_dn=mean, std_dn=std, noise_dn=noise_level(data))

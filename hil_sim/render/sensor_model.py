"""Camera sensor model: scene radiance to pixel values (exposure, Gaussian read and shot noise, gain,
clipping, quantisation), in one fused parallel pass.

Gaussian samples come from a 16-bit inverse-CDF table: each pixel draws a uniform 16-bit integer k
(numpy's `Generator.integers`) and takes the standard normal quantile at (k + 0.5) / 65536. This is
exactly symmetric, resolves the distribution far below a grey level, and cuts the tails beyond 4.3
sigma (probability 1.7e-5); it costs a tenth of numpy's ziggurat normals (1.7 ms against 19.5 ms for a
1024 x 1024 pair, whose whole render budget is 200 ms).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from statistics import NormalDist

import numpy as np
from numba import njit, prange

FloatArray = np.ndarray

# Signal (fraction of full scale) per unit radiance at exposure 1 and gain 1: puts sunlit regolith at
# mid-grey, leaving headroom for bright rocks and sky.
CALIBRATION = 2.0

GAUSSIAN_LEVELS = 1 << 16


@cache
def gaussian_table() -> FloatArray:
    """Standard normal quantiles at the midpoints of GAUSSIAN_LEVELS equal probability bins (float32)."""
    quantile = NormalDist().inv_cdf
    return np.array([quantile((k + 0.5) / GAUSSIAN_LEVELS) for k in range(GAUSSIAN_LEVELS)], dtype=np.float32)


def noise_draws(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """One uniform 16-bit draw per pixel: the index into `gaussian_table` of its normal sample."""
    return rng.integers(0, GAUSSIAN_LEVELS, size=shape, dtype=np.uint16)


@dataclass(frozen=True)
class SensorNoise:
    """Additive Gaussian sensor noise in fractions of full scale: variance = read^2 + shot^2 * signal
    (photon shot noise in the Gaussian limit). Applied before gain, so gain amplifies it too."""

    read_noise: float = 0.004
    shot_noise: float = 0.01

    def __post_init__(self) -> None:
        if self.read_noise < 0 or self.shot_noise < 0:
            raise ValueError(f"SensorNoise: read_noise and shot_noise must be >= 0, got {self}")


@njit(cache=True, fastmath=False, parallel=True, nogil=True)
def _expose_into(
    radiance: FloatArray, draws: np.ndarray, table: FloatArray, scale: float, read2: float, shot2: float,
    gain: float, with_noise: bool, to_uint8: bool, out: np.ndarray,
) -> None:
    """out = clip(gain * (s + sqrt(read2 + shot2 * max(s, 0)) * n), 0, 1) with s = scale * radiance and
    n = table[draw], in float32 arithmetic (as numpy would do it); uint8 outputs are rounded half to even."""
    scale32 = np.float32(scale)
    read32 = np.float32(read2)
    shot32 = np.float32(shot2)
    gain32 = np.float32(gain)
    zero = np.float32(0.0)
    one = np.float32(1.0)
    full_scale = np.float32(255.0)
    for k in prange(radiance.size):
        signal = radiance[k] * scale32
        if with_noise:
            signal = signal + np.sqrt(read32 + shot32 * max(signal, zero)) * table[draws[k]]
        image = min(max(signal * gain32, zero), one)
        if to_uint8:
            out[k] = np.uint8(np.rint(image * full_scale))
        else:
            out[k] = image


def expose(
    radiance: FloatArray,
    exposure: float,
    *,
    gain: float = 1.0,
    noise: SensorNoise | None = None,
    rng: np.random.Generator | None = None,
    output_dtype: type = np.float32,
) -> FloatArray:
    """Sensor model for a frame or a stack of frames (e.g. (n, H, W)): signal = exposure * calibration *
    radiance, plus noise (only when `rng` is given), times gain, clipped to full scale; float32 in
    [0, 1] or uint8, the shape of `radiance`."""
    if not (exposure > 0 and gain > 0):
        raise ValueError(f"expose: exposure and gain must be > 0, got {exposure}, {gain}")
    if output_dtype not in (np.float32, np.uint8):
        raise ValueError(f"expose: output_dtype must be numpy.float32 or numpy.uint8, got {output_dtype}")
    source = np.ascontiguousarray(radiance, dtype=np.float32)
    model = noise or SensorNoise()
    draws = noise_draws(rng, source.shape) if rng is not None else np.empty(0, dtype=np.uint16)
    out = np.empty(source.shape, dtype=output_dtype)
    _expose_into(
        source.reshape(-1), draws.reshape(-1), gaussian_table(), exposure * CALIBRATION, model.read_noise**2,
        model.shot_noise**2, gain, rng is not None, output_dtype is np.uint8, out.reshape(-1),
    )
    return out

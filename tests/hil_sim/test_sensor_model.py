"""The fused sensor model against a plain numpy statement of the same model."""

from __future__ import annotations

from statistics import NormalDist

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hil_sim.render.sensor_model import CALIBRATION, GAUSSIAN_LEVELS, SensorNoise, expose, gaussian_table


def numpy_expose(
    radiance: np.ndarray, exposure: float, gain: float, noise: SensorNoise, normals: np.ndarray | None, to_uint8: bool
) -> np.ndarray:
    """The model in numpy's float32 arithmetic: the reference the fused kernel must equal."""
    signal = radiance.astype(np.float32) * np.float32(exposure * CALIBRATION)
    if normals is not None:
        sigma = np.sqrt(np.float32(noise.read_noise**2) + np.float32(noise.shot_noise**2) * np.maximum(signal, 0.0))
        signal = signal + sigma * normals
    image = np.clip(signal * np.float32(gain), 0.0, 1.0, dtype=np.float32)
    return np.rint(image * 255.0).astype(np.uint8) if to_uint8 else image


def reference_normals(seed: int, shape: tuple[int, ...]) -> np.ndarray:
    """The documented noise, drawn by hand: a uniform 16-bit index per pixel, its normal quantile."""
    draws = np.random.default_rng(seed).integers(0, GAUSSIAN_LEVELS, size=shape, dtype=np.uint16)
    quantile = NormalDist().inv_cdf
    return np.array([quantile((k + 0.5) / GAUSSIAN_LEVELS) for k in draws.ravel()], dtype=np.float32).reshape(shape)


radiance_stacks = arrays(
    np.float32,
    st.tuples(st.integers(1, 3), st.integers(1, 17), st.integers(1, 17)),
    elements=st.floats(-0.125, 1.5, width=32),
)


@settings(max_examples=60, deadline=None)
@given(
    radiance=radiance_stacks,
    exposure=st.floats(0.05, 3.0),
    gain=st.floats(0.2, 4.0),
    read=st.floats(0.0, 0.05),
    shot=st.floats(0.0, 0.05),
    seed=st.integers(0, 2**32 - 1),
    to_uint8=st.booleans(),
)
def test_fused_model_equals_the_numpy_model(
    radiance: np.ndarray, exposure: float, gain: float, read: float, shot: float, seed: int, to_uint8: bool
) -> None:
    noise = SensorNoise(read, shot)
    dtype = np.uint8 if to_uint8 else np.float32
    clean = expose(radiance, exposure, gain=gain, noise=noise, output_dtype=dtype)
    assert clean.shape == radiance.shape and clean.dtype == dtype
    assert np.array_equal(clean, numpy_expose(radiance, exposure, gain, noise, None, to_uint8))
    noisy = expose(radiance, exposure, gain=gain, noise=noise, rng=np.random.default_rng(seed), output_dtype=dtype)
    reference = numpy_expose(radiance, exposure, gain, noise, reference_normals(seed, radiance.shape), to_uint8)
    assert np.array_equal(noisy, reference)


def test_gaussian_table_is_a_standard_normal() -> None:
    table = gaussian_table().astype(np.float64)
    assert table.shape == (GAUSSIAN_LEVELS,) and np.all(np.diff(table) > 0)
    assert np.array_equal(table, -table[::-1]), "exactly symmetric, so the noise has zero mean"
    assert float(np.std(table)) == pytest.approx(1.0, abs=2e-4)
    assert 4.2 < table[-1] < 4.4, "tails cut at about 4.3 sigma"
    step = np.diff(table)[GAUSSIAN_LEVELS // 2]
    assert step < 1e-4, "finer than any grey level of a 0.004 full-scale read noise"


def test_noise_has_the_modelled_variance() -> None:
    radiance = np.full((2, 256, 256), 0.2, dtype=np.float32)
    noise = SensorNoise(read_noise=0.01, shot_noise=0.03)
    image = expose(radiance, 1.0, noise=noise, rng=np.random.default_rng(0))
    signal = 0.2 * CALIBRATION
    assert float(np.mean(image)) == pytest.approx(signal, abs=1e-3)
    assert float(np.std(image)) == pytest.approx(np.sqrt(0.01**2 + 0.03**2 * signal), rel=0.02)
    residual = image - signal
    assert abs(float(np.corrcoef(residual[0].ravel(), residual[1].ravel())[0, 1])) < 0.01, "frames independent"
    neighbours = float(np.corrcoef(residual[:, :, 1:].ravel(), residual[:, :, :-1].ravel())[0, 1])
    assert abs(neighbours) < 0.01, "pixels independent"


def test_bad_sensor_settings_are_refused() -> None:
    radiance = np.zeros((4, 4), dtype=np.float32)
    with pytest.raises(ValueError, match="exposure and gain"):
        expose(radiance, 1.0, gain=0.0)
    with pytest.raises(ValueError, match="output_dtype"):
        expose(radiance, 1.0, output_dtype=np.float64)
    with pytest.raises(ValueError, match="read_noise"):
        SensorNoise(read_noise=-1.0)

"""The robust flow-model fit: normal equations solved per round give LAPACK's least-squares answer."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.optical_flow.flow_models import (
    _NONZERO_U,
    _NONZERO_V,
    MODELS,
    FlowSample,
    _design,
    _normal_equations,
    fit_flow_model,
    image_frame,
    parameter_count,
)


def _dense_design(kind: str, points: np.ndarray) -> np.ndarray:
    au, av = _design(kind, points)
    return np.concatenate([au.T, av.T])


@settings(max_examples=60, deadline=None)
@given(kind=st.sampled_from(MODELS), seed=st.integers(0, 10_000), count=st.integers(20, 400))
def test_normal_equations_equal_the_dense_products(kind: str, seed: int, count: int) -> None:
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1.0, 1.0, (count, 2))
    tu, tv = rng.normal(size=count), rng.normal(size=count)
    weight = (rng.random(count) < 0.8).astype(np.float64)
    au, av = _design(kind, points)
    code = MODELS.index(kind)
    n = parameter_count(kind)
    ata, atb = np.empty((n, n)), np.empty(n)
    _normal_equations(au, av, _NONZERO_U[code], _NONZERO_V[code], tu, tv, weight, ata, atb)
    dense = _dense_design(kind, points)
    w = np.concatenate([weight, weight])
    assert np.allclose(ata, dense.T @ (dense * w[:, None]), rtol=1e-12, atol=1e-12)
    assert np.allclose(atb, dense.T @ (w * np.concatenate([tu, tv])), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kind", MODELS)
def test_fit_recovers_a_known_model_as_lstsq_does(kind: str) -> None:
    rng = np.random.default_rng(1)
    centre, scale = image_frame(96, 128)
    points = np.stack(np.meshgrid(np.arange(0, 128, 3.0), np.arange(0, 96, 3.0)), axis=-1).reshape(-1, 2)
    normalised = (points - np.asarray(centre)) / scale
    params = rng.normal(scale=0.05, size=parameter_count(kind))
    dense = _dense_design(kind, normalised)
    vectors = (dense @ params).reshape(2, -1).T * scale + rng.normal(scale=0.01, size=(len(points), 2))
    vectors[::17] += 3.0  # outliers the trimming must drop
    model = fit_flow_model(FlowSample(points, vectors, 1), kind, centre, scale)
    assert model is not None
    inliers = np.ones(len(points), bool)
    inliers[::17] = False
    rows = np.concatenate([inliers, inliers])
    reference = np.linalg.lstsq(dense[rows], (vectors.T.reshape(-1) / scale)[rows], rcond=None)[0]
    assert model.inliers == int(inliers.sum())
    assert np.allclose(model.params, reference, rtol=1e-9, atol=1e-12)
    predicted = model.predict(points[inliers])
    assert np.abs(predicted - vectors[inliers]).max() < 0.06

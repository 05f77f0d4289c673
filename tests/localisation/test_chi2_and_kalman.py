"""Chi-square gates against scipy, and the numpy Kalman maths against filterpy on linear systems."""

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from filterpy.kalman import predict as filterpy_predict
from filterpy.kalman import update as filterpy_update
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from components.localisation.chi2 import chi2_quantile, chi2_survival
from components.localisation.kalman import (
    innovation,
    joseph_update,
    kalman_gain,
    optimal_covariance_update,
    predict_covariance,
)


@pytest.mark.parametrize("dof", [1, 2, 3, 4, 5, 6, 9])
@pytest.mark.parametrize("probability", [0.5, 0.9, 0.95, 0.99, 0.999, 1.0 - 1e-9])
def test_chi2_quantile_matches_scipy(dof, probability):
    assert chi2_quantile(probability, dof) == pytest.approx(chi2.ppf(probability, dof), rel=1e-10)


@pytest.mark.parametrize("dof", [1, 2, 3, 6, 7])
def test_chi2_survival_matches_scipy(dof):
    for x in (0.01, 0.5, 3.0, 12.0, 40.0):
        assert chi2_survival(x, dof) == pytest.approx(chi2.sf(x, dof), rel=1e-12, abs=1e-300)


def test_chi2_probability_one_disables_the_gate_and_bad_args_raise():
    assert chi2_quantile(1.0, 4) == float("inf")
    with pytest.raises(ValueError, match="probability"):
        chi2_quantile(0.0, 3)
    with pytest.raises(ValueError, match="dof"):
        chi2_quantile(0.9, 0)


def _random_spd(rng, n, scale=1.0):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T + n * np.eye(n))


@settings(max_examples=50, deadline=None, derandomize=True)
@given(st.integers(0, 10_000), st.integers(2, 22), st.integers(1, 6))
def test_update_matches_filterpy_functional_form(seed, dim_x, dim_z):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=dim_x)
    P = _random_spd(rng, dim_x)
    H = rng.normal(size=(dim_z, dim_x))
    R = _random_spd(rng, dim_z, 0.1)
    z = rng.normal(size=dim_z)

    x_ref, P_ref, y_ref, K_ref, S_ref, _ = filterpy_update(x, P, z, R, H, return_all=True)
    inn = innovation(P, H, R, z - H @ x)
    K = kalman_gain(inn)
    assert np.allclose(inn.y, y_ref)
    assert np.allclose(inn.S, S_ref)
    assert np.allclose(K, K_ref)
    assert np.allclose(x + K @ inn.y, x_ref)
    assert np.allclose(joseph_update(P, H, R, K), P_ref, atol=1e-9)
    assert np.allclose(optimal_covariance_update(P, inn, K), P_ref, atol=1e-9)
    assert inn.nis == pytest.approx(float(y_ref @ np.linalg.solve(S_ref, y_ref)))


def test_predict_and_update_track_filterpy_kalman_filter_over_a_sequence():
    rng = np.random.default_rng(7)
    dim_x, dim_z = 6, 2
    F = np.eye(dim_x) + np.diag(np.full(dim_x - 1, 0.1), 1)
    Q = 1e-3 * np.eye(dim_x)
    H = rng.normal(size=(dim_z, dim_x))
    R = 0.05 * np.eye(dim_z)
    reference = KalmanFilter(dim_x=dim_x, dim_z=dim_z)
    reference.F, reference.Q, reference.H, reference.R = F, Q, H, R
    reference.x = np.zeros(dim_x)
    reference.P = np.eye(dim_x)
    x, P = np.zeros(dim_x), np.eye(dim_x)
    for _ in range(50):
        z = rng.normal(size=dim_z)
        reference.predict()
        reference.update(z)
        x_pred, _ = filterpy_predict(x, P, F, Q)
        P = predict_covariance(P, F, Q)
        inn = innovation(P, H, R, z - H @ x_pred)
        K = kalman_gain(inn)
        x = x_pred + K @ inn.y
        P = joseph_update(P, H, R, K)
        assert np.allclose(x, reference.x)
        assert np.allclose(P, reference.P)


def test_singular_innovation_covariance_gives_nan_nis():
    P = np.zeros((2, 2))
    H = np.eye(2)
    inn = innovation(P, H, np.zeros((2, 2)), np.ones(2))
    assert np.isnan(inn.nis)

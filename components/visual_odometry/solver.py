"""Robust (Huber) Levenberg-Marquardt for 2-D image residuals, and the covariance of its solution.

Residuals come per observation as 2-vectors, so the Huber weight is taken on each observation's
residual length (one weight per feature, not per coordinate).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]
State = TypeVar("State")

_INITIAL_DAMPING = 1e-6
_MAX_DAMPING = 1e8
_RELATIVE_COST_TOLERANCE = 1e-12
_MAX_CONDITION = 1e12


@dataclass(frozen=True)
class FitOutcome(Generic[State]):
    """Where the fit stopped: state, residuals ``[N, 2]``, Jacobian ``[N, 2, k]``, Huber weights ``[N]``."""

    state: State
    residuals: Array
    jacobian: Array
    weights: Array
    iterations: int
    converged: bool


def huber_weights(residuals: Array, threshold: float) -> Array:
    """IRLS weights of the Huber loss on each observation's residual length."""
    lengths = np.linalg.norm(residuals, axis=1)
    return np.where(lengths <= threshold, 1.0, threshold / np.maximum(lengths, 1e-300))


def huber_cost(residuals: Array, threshold: float) -> float:
    """Sum of the Huber loss over observations: quadratic within ``threshold``, linear beyond."""
    lengths = np.linalg.norm(residuals, axis=1)
    quadratic = 0.5 * lengths**2
    linear = threshold * lengths - 0.5 * threshold**2
    return float(np.sum(np.where(lengths <= threshold, quadratic, linear)))


def robust_least_squares(
    initial: State,
    evaluate: Callable[[State], tuple[Array, Array]],
    retract: Callable[[State, Array], State],
    *,
    huber_threshold: float,
    max_iterations: int,
    tolerance: float,
    prior: Callable[[State], tuple[Array, Array]] | None = None,
    information_tolerance: float = 0.0,
) -> FitOutcome[State]:
    """Minimise the Huber cost of ``evaluate(state) -> (residuals [N, 2], d residuals/d step [N, 2, k])``.

    ``retract(state, step)`` applies a k-vector step (for rotations, on the manifold). Converged means a
    step shorter than ``tolerance`` (or no further decrease of the cost) was reached within
    ``max_iterations``. ``prior(state) -> (r [m], dr/d step [m, k])`` adds ``0.5 |r|^2`` to the cost, never
    down-weighted: a Gaussian prior on weakly observed parameters, whitened to pixel units.
    ``information_tolerance`` (px^2) also counts a step as converged when ``step^T H step`` (H the
    Gauss-Newton information) is below it: a step far inside the parameters' uncertainty. Without it,
    a weakly observed parameter whose Gauss-Newton curvature is poor can creep for many iterations.
    """

    def total_cost(state: State, residuals: Array) -> float:
        cost = huber_cost(residuals, huber_threshold)
        if prior is not None:
            r_prior, _ = prior(state)
            cost += 0.5 * float(r_prior @ r_prior)
        return cost

    state = initial
    residuals, jacobian = evaluate(state)
    cost = total_cost(state, residuals)
    damping = _INITIAL_DAMPING
    iterations = 0
    converged = False
    while iterations < max_iterations and not converged:
        iterations += 1
        weights = huber_weights(residuals, huber_threshold)
        hessian = np.einsum("n,nik,nil->kl", weights, jacobian, jacobian)
        gradient = np.einsum("n,nik,ni->k", weights, jacobian, residuals)
        if prior is not None:
            r_prior, J_prior = prior(state)
            hessian = hessian + J_prior.T @ J_prior
            gradient = gradient + J_prior.T @ r_prior
        while True:
            damped = hessian + damping * np.diag(np.diag(hessian))
            try:
                step = -np.linalg.solve(damped, gradient)
            except np.linalg.LinAlgError:
                return FitOutcome(state, residuals, jacobian, weights, iterations, False)
            if float(np.linalg.norm(step)) < tolerance or float(step @ hessian @ step) < information_tolerance:
                converged = True
                break
            candidate = retract(state, step)
            candidate_residuals, candidate_jacobian = evaluate(candidate)
            candidate_cost = total_cost(candidate, candidate_residuals)
            if np.isfinite(candidate_cost) and candidate_cost <= cost:
                decrease = cost - candidate_cost
                state, residuals, jacobian, cost = candidate, candidate_residuals, candidate_jacobian, candidate_cost
                damping = max(damping / 10.0, 1e-12)
                converged = decrease <= _RELATIVE_COST_TOLERANCE * max(cost, 1e-300)
                break
            damping *= 10.0
            if damping > _MAX_DAMPING:
                converged = True
                break
    weights = huber_weights(residuals, huber_threshold)
    return FitOutcome(state, residuals, jacobian, weights, iterations, converged)


def residual_rms(residuals: Array) -> float:
    """Root-mean-square of the residual coordinates (pixels for image residuals)."""
    return float(np.sqrt(np.mean(residuals**2)))


def within(residuals: Array, threshold: float) -> Array:
    """The observations ``[N, 2]`` whose residual length is at most ``threshold``."""
    return residuals[np.linalg.norm(residuals, axis=1) <= threshold]


def fit_covariance(
    outcome: FitOutcome[State],
    min_sigma: float,
    noise_residuals: Array | None = None,
    prior_information: Array | None = None,
) -> Array | None:
    """``sigma^2 (J^T W J)^-1`` at the solution, sigma^2 the residual variance (floored at ``min_sigma^2``).

    ``noise_residuals`` (default: the fit's own, Huber-weighted) sets sigma^2. Passing the residuals of all
    observations within the RANSAC threshold keeps sigma honest when an adaptive gate has trimmed the tail
    of the fitted set, which would otherwise shrink the estimate. ``prior_information`` (k x k, inverse
    state units squared) is a Gaussian prior's information added to the data's: ``(J^T W J / sigma^2 +
    prior)^-1``. ``None`` when the information matrix is (numerically) singular: the geometry does not
    determine every parameter.
    """
    weights, jacobian = outcome.weights, outcome.jacobian
    n_parameters = jacobian.shape[2]
    if noise_residuals is None:
        squares = float(np.sum(weights * np.sum(outcome.residuals**2, axis=1)))
        dof = max(2 * len(outcome.residuals) - n_parameters, 1)
    else:
        squares = float(np.sum(noise_residuals**2))
        dof = max(2 * len(noise_residuals) - n_parameters, 1)
    variance = max(squares / dof, min_sigma**2)
    information = np.einsum("n,nik,nil->kl", weights, jacobian, jacobian) / variance
    if prior_information is not None:
        information = information + prior_information
    if np.linalg.cond(information) > _MAX_CONDITION:
        return None
    cov = np.linalg.inv(information)
    return np.asarray(0.5 * (cov + cov.T), dtype=np.float64)


def refit_with_inlier_gate(
    initial: State,
    inliers: NDArray[np.bool_],
    fit: Callable[[State, NDArray[np.bool_]], FitOutcome[State]],
    residuals_of_all: Callable[[State], Array],
    *,
    max_threshold: float,
    median_factor: float,
    min_inliers: int,
    rounds: int = 2,
) -> tuple[FitOutcome[State], NDArray[np.bool_], int]:
    """Fit on the RANSAC inliers, then re-gate all observations and refit while the inlier set changes.

    The gate is ``median_factor`` times the median residual length of the current inliers (at most
    ``max_threshold``): it adapts to the actual tracking noise, so mild outliers that hide below a fixed
    RANSAC threshold on small motions (rock tops for the ground fit) are still dropped.
    Returns ``(final fit, inlier mask, total iterations)``.
    """
    outcome = fit(initial, inliers)
    iterations = outcome.iterations
    for _ in range(rounds):
        lengths = np.linalg.norm(residuals_of_all(outcome.state), axis=1)
        threshold = min(max_threshold, median_factor * float(np.median(lengths[inliers])))
        gated = lengths <= threshold
        if np.count_nonzero(gated) < min_inliers or np.array_equal(gated, inliers):
            break
        inliers = gated
        outcome = fit(outcome.state, inliers)
        iterations += outcome.iterations
    return outcome, inliers, iterations

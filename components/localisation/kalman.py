"""Kalman filter covariance maths in filterpy's names (x, P, Q, R, F, H, K, y, S), in plain numpy.

These are the functional forms of ``filterpy.kalman.predict`` / ``filterpy.kalman.update`` split so that
an error-state filter can use them: the *gate* (innovation covariance and NIS) is computed before any
state change, the gain is a separate step (so a caller can zero the rows of states it only *considers*,
Schmidt-Kalman style), and the correction ``dx = K y`` is left to the caller to inject into its nominal
state. ``joseph_update`` is filterpy's Joseph form, valid for any gain; ``optimal_covariance_update`` is
the cheaper form for the optimal gain that the rover filter uses on its hot path.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import NamedTuple, cast

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def predict_covariance(P: FloatArray, F: FloatArray, Q: FloatArray) -> FloatArray:
    """``F P F^T + Q``, symmetrised (filterpy's predict for the covariance)."""
    P_new = F @ P @ F.T + Q
    return 0.5 * (P_new + P_new.T)


class Innovation(NamedTuple):
    """Innovation statistics of one measurement, computed before deciding to apply it."""

    y: FloatArray
    S: FloatArray
    S_inv: FloatArray
    PHt: FloatArray
    nis: float


def innovation(P: FloatArray, H: FloatArray, R: FloatArray, y: FloatArray) -> Innovation:
    """``S = H P H^T + R`` and the normalised innovation squared ``y^T S^-1 y`` (``nan`` if ``S`` is bad)."""
    PHt = P @ H.T
    S = H @ PHt + R
    try:
        S_inv = cast(FloatArray, np.linalg.inv(S))
    except np.linalg.LinAlgError:
        return Innovation(y=y, S=S, S_inv=np.full(S.shape, math.nan), PHt=PHt, nis=math.nan)
    nis = float(y @ S_inv @ y)
    if nis < 0.0:
        nis = math.nan
    return Innovation(y=y, S=S, S_inv=S_inv, PHt=PHt, nis=nis)


def kalman_gain(inn: Innovation) -> FloatArray:
    """Optimal gain ``K = P Hᵀ S⁻¹``."""
    return inn.PHt @ inn.S_inv


def optimal_covariance_update(P: FloatArray, inn: Innovation, K: FloatArray) -> FloatArray:
    """``P - K (P Hᵀ)ᵀ = P - K S Kᵀ``, symmetrised: the posterior covariance for the optimal gain ``K``.

    Two matrix products instead of the Joseph form's six; exact in arithmetic for the optimal gain.
    """
    P_new = P - K @ inn.PHt.T
    return 0.5 * (P_new + P_new.T)


def joseph_update(P: FloatArray, H: FloatArray, R: FloatArray, K: FloatArray) -> FloatArray:
    """``P = (I-KH) P (I-KH)ᵀ + K R Kᵀ``, valid for any gain ``K`` (also a Schmidt gain with zeroed rows)."""
    I_KH = _identity(P.shape[0]) - K @ H
    P_new = I_KH @ P @ I_KH.T + K @ R @ K.T
    return 0.5 * (P_new + P_new.T)


@lru_cache(maxsize=8)
def _identity(n: int) -> FloatArray:
    identity = np.eye(n)
    identity.flags.writeable = False
    return identity

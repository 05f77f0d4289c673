"""MER-style acceptance checks shared by the stereo and monocular pipelines: each returns '' or a reason."""

from __future__ import annotations

import numpy as np

from components.visual_odometry.geometry import Pose, rotation_angle
from components.visual_odometry.result import VOParams


def too_few_features(n: int, stage: str, params: VOParams) -> str:
    """Reason text for a pipeline stage that kept fewer than ``min_features`` features."""
    return f"too few features: {n} < {params.min_features} ({stage})"


def inlier_ratio_check(n_inliers: int, n_candidates: int, params: VOParams) -> str:
    """'' if enough of the candidates agree with the robust fit, else why not."""
    if n_inliers < params.min_inlier_ratio * n_candidates:
        ratio = n_inliers / max(n_candidates, 1)
        return f"inlier ratio too low: {ratio:.2f} < {params.min_inlier_ratio} ({n_inliers}/{n_candidates})"
    if n_inliers < params.min_features:
        return too_few_features(n_inliers, "inliers", params)
    return ""


def convergence_check(converged: bool, rms_px: float, params: VOParams) -> str:
    """'' if the refinement converged within its iteration budget with a small residual, else why not."""
    if not converged:
        return f"fit did not converge within {params.max_iterations} iterations"
    if not rms_px <= params.max_rms_px:
        return f"residual RMS too high: {rms_px:.3f} px > {params.max_rms_px} px"
    return ""


def motion_check(pose: Pose, params: VOParams) -> str:
    """'' if the motion is within the per-frame limits, else why not."""
    translation = float(np.linalg.norm(pose.t))
    if translation > params.max_translation_m:
        return f"implausible motion: translation {translation:.3f} m > {params.max_translation_m} m"
    rotation = float(np.degrees(rotation_angle(pose.R)))
    if rotation > params.max_rotation_deg:
        return f"implausible motion: rotation {rotation:.2f} deg > {params.max_rotation_deg} deg"
    return ""


DEGENERATE = "degenerate geometry: the features do not determine the motion (singular information matrix)"

"""Lucas-Kanade optical flow (the seed paper's eqs. 3-4) and its flow-field features, as pure functions.

- ``dense_lk(prev, curr, **params) -> (flow, valid)``: dense pyramidal iterative LK.
- ``sparse_lk(prev, curr, points, **params) -> (points_in_curr, status)``: tracked points.
- ``select_landmarks``, ``moving_pattern_windows``: the seed's characteristic features.
- ``focus_of_expansion``, ``divergence``, ``estimate_ttc``: motion characteristics.
- ``draw_flow_overlay``: the seed's picture of flow vectors and object windows.

Only numpy, OpenCV and numba (small fitting kernels) are imported.
"""

from components.optical_flow.expansion import divergence, estimate_ttc, focus_of_expansion
from components.optical_flow.features import ObjectWindow, moving_pattern_windows, select_landmarks
from components.optical_flow.lucas_kanade import dense_lk
from components.optical_flow.overlay import draw_flow_overlay
from components.optical_flow.sparse import sparse_lk

__all__ = [
    "ObjectWindow",
    "dense_lk",
    "divergence",
    "draw_flow_overlay",
    "estimate_ttc",
    "focus_of_expansion",
    "moving_pattern_windows",
    "select_landmarks",
    "sparse_lk",
]

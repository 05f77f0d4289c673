"""Input checks shared by the optical-flow functions.

Every check raises ``ValueError`` naming the argument and what is wrong, so a caller sees at once
which input to fix. Accepted images are uint8 (0-255) or float32/float64 already scaled to [0, 1].
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

Array = np.ndarray  # internal images of any dtype, as OpenCV returns them
FloatImage = npt.NDArray[np.float32]
FlowField = npt.NDArray[np.float32]
BoolMask = npt.NDArray[np.bool_]

_FLOAT_DTYPES = (np.float32, np.float64)


def _require_array(name: str, value: object) -> np.ndarray:
    if not isinstance(value, np.ndarray):
        raise ValueError(f"{name}: expected a numpy array, got {type(value).__name__}")
    return value


def check_gray_image(name: str, image: object) -> np.ndarray:
    """Check one grayscale image (uint8, or float in [0, 1]); return it C-contiguous, float64 as float32."""
    array = _require_array(name, image)
    if array.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D grayscale image [H, W], got ndim={array.ndim} "
                         f"with shape {array.shape}")
    if array.size == 0:
        raise ValueError(f"{name}: image is empty (shape {array.shape})")
    if array.dtype == np.uint8:
        return np.ascontiguousarray(array)
    if array.dtype not in _FLOAT_DTYPES:
        raise ValueError(f"{name}: unsupported dtype {array.dtype}; use uint8 or float32/float64 in [0, 1]")
    low, high = float(array.min()), float(array.max())  # NaN propagates through min and max
    if not (math.isfinite(low) and math.isfinite(high)):
        raise ValueError(f"{name}: image contains NaN or infinite values")
    if low < 0.0 or high > 1.0:
        raise ValueError(f"{name}: float images must lie in [0, 1], got values in [{low:g}, {high:g}]")
    return np.ascontiguousarray(array, dtype=np.float32)


def check_image_pair(prev: object, curr: object) -> tuple[np.ndarray, np.ndarray]:
    """Check two frames of one sequence (same shape; dtypes may differ) and return them as checked."""
    prev_f = check_gray_image("prev", prev)
    curr_f = check_gray_image("curr", curr)
    if prev_f.shape != curr_f.shape:
        raise ValueError(f"curr: shape {curr_f.shape} does not match prev shape {prev_f.shape}")
    return prev_f, curr_f


def to_unit_float(image: np.ndarray) -> FloatImage:
    """A checked image as float32 in [0, 1]."""
    if image.dtype == np.uint8:
        return np.multiply(image, np.float32(1.0 / 255.0), dtype=np.float32)
    return np.asarray(image, dtype=np.float32)


def check_points(name: str, points: object) -> npt.NDArray[np.float32]:
    """Check a point list [N, 2] of (x, y) pixel coordinates and return it as float32."""
    array = _require_array(name, points)
    if array.ndim != 2 or array.shape[1] != 2:
        raise ValueError(f"{name}: expected shape [N, 2] of (x, y), got shape {array.shape}")
    if not (np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)):
        raise ValueError(f"{name}: unsupported dtype {array.dtype}; use a float or integer array")
    converted = np.ascontiguousarray(array, dtype=np.float32)
    if not np.isfinite(converted).all():
        raise ValueError(f"{name}: points contain NaN or infinite values")
    return converted


def check_flow(flow: object, valid: object) -> tuple[FlowField, BoolMask]:
    """Check a flow field [H, W, 2] with its validity mask [H, W]; flow must be finite where valid."""
    flow_array = _require_array("flow", flow)
    valid_array = _require_array("valid", valid)
    if flow_array.ndim != 3 or flow_array.shape[2] != 2:
        raise ValueError(f"flow: expected shape [H, W, 2] of (dx, dy), got shape {flow_array.shape}")
    if flow_array.shape[0] == 0 or flow_array.shape[1] == 0:
        raise ValueError(f"flow: field is empty (shape {flow_array.shape})")
    if flow_array.dtype not in _FLOAT_DTYPES:
        raise ValueError(f"flow: unsupported dtype {flow_array.dtype}; use float32 or float64")
    if valid_array.dtype != np.bool_:
        raise ValueError(f"valid: expected a bool mask, got dtype {valid_array.dtype}")
    if valid_array.shape != flow_array.shape[:2]:
        raise ValueError(f"valid: shape {valid_array.shape} does not match flow shape {flow_array.shape[:2]}")
    flow_f = np.asarray(flow_array, dtype=np.float32)
    if not np.isfinite(flow_f[valid_array]).all():
        raise ValueError("flow: contains NaN or infinite vectors at pixels marked valid")
    return flow_f, valid_array


def to_uint8(image: np.ndarray) -> npt.NDArray[np.uint8]:
    """A checked image as uint8 (float [0, 1] scaled by 255 and rounded), for OpenCV's 8-bit-only routines."""
    if image.dtype == np.uint8:
        return image
    return np.asarray(np.rint(np.asarray(image, np.float32) * np.float32(255.0)), np.uint8)


def check_prior_flow(prior: object, shape: tuple[int, ...]) -> FlowField:
    """Check an initial flow guess [H, W, 2] of (dx, dy) for images of ``shape``: finite, float."""
    array = _require_array("prior", prior)
    if array.ndim != 3 or array.shape[2] != 2 or array.shape[:2] != tuple(shape[:2]):
        raise ValueError(f"prior: expected shape {(*shape[:2], 2)} of (dx, dy), got shape {array.shape}")
    if array.dtype not in _FLOAT_DTYPES:
        raise ValueError(f"prior: unsupported dtype {array.dtype}; use float32 or float64")
    converted = np.ascontiguousarray(array, dtype=np.float32)
    if not np.isfinite(converted).all():
        raise ValueError("prior: contains NaN or infinite vectors")
    return converted

"""Test and benchmark imagery for optical flow: real photographs with exactly known motion.

scikit-image (a development dependency) ships the photographs; it is imported only when one is asked for.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt


def gray_photo(name: str, size: int) -> npt.NDArray[np.float32]:
    """The scikit-image photograph `name` as gray float32 in [0, 1], its centre square area-resized to
    `size` x `size`."""
    from skimage import data

    image = np.asarray(getattr(data, name)())
    if image.ndim == 3:
        image = cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_RGB2GRAY)
    height, width = image.shape
    side = min(height, width)
    top, left = (height - side) // 2, (width - side) // 2
    square = image[top:top + side, left:left + side].astype(np.float32) / 255.0
    return np.asarray(cv2.resize(square, (size, size), interpolation=cv2.INTER_AREA), dtype=np.float32)

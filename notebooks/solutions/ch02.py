"""Notebook 02, exercise 1: a pinhole camera's intrinsics from MuJoCo's field of view."""

import math

import numpy as np


def intrinsics_from_fovy(fovy_deg: float, width_px: int, height_px: int) -> np.ndarray:
    """(3, 3) K of a camera with vertical field of view ``fovy_deg`` rendered at width x height:
    square pixels, f = (H/2) / tan(fovy/2), the principal point at the image centre in OpenCV's
    pixel-centre convention, (W/2 - 1/2, H/2 - 1/2)."""
    f = 0.5 * height_px / math.tan(math.radians(fovy_deg) / 2)
    return np.array([[f, 0.0, width_px / 2 - 0.5], [0.0, f, height_px / 2 - 0.5], [0.0, 0.0, 1.0]])

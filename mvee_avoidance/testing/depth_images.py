"""Depth images stored as 16-bit PNGs (the real frames kept with the tests)."""

import cv2
import numpy as np

__all__ = ['load_depth_mm']


def load_depth_mm(path) -> np.ndarray:
    """
    Read a 16-bit millimetre depth PNG as metres.

    Returns (H, W) float32 metres, NaN where the sensor gave no reading (0). Raises ValueError
    when the file cannot be read or is not 16-bit single-channel.
    """
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
        raise ValueError(f'{path}: not a 16-bit single-channel depth PNG')
    depth = raw.astype(np.float32) * np.float32(1e-3)
    depth[raw == 0] = np.nan
    return depth

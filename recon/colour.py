"""Colour conversion, in one place: RGB 0..255 to CIELab (D65, OpenCV's float conversion).

L is 0..100, a and b about -128..127 (Delta E units).
"""
from __future__ import annotations

import cv2
import numpy as np

from .arrays import checked


def rgb_to_lab(rgb: np.ndarray) -> np.ndarray:
    """CIELab ``(..., 3)`` float32 of RGB 0..255 ``(..., 3)`` (any float or integer dtype)."""
    a = checked("rgb", rgb, (..., 3), dtype=np.float32)
    shp = a.shape
    if a.size == 0:
        return np.zeros(shp, np.float32)
    # one row of pixels: OpenCV converts row by row, and an (N, 1) image is N rows (6x slower)
    return cv2.cvtColor(a.reshape(1, -1, 3) / np.float32(255.0), cv2.COLOR_RGB2Lab).reshape(shp)

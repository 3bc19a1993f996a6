"""Boundary normals from the weighted neighbour window of sec. 3.2.1, eqs. (3.8)-(3.13).

The normal of a boundary pixel is the inverted sum of the vectors to its object neighbours inside
a circular 7 x 7 window: N = normalize(-(sum M_x, sum M_y)), M_x = M_x0 o M_p o M_w,
M_y = M_y0 o M_p o M_w. Vectors are in image axes (x = column, y = row).
"""
from __future__ import annotations

import cv2
import numpy as np

from .params import NORMAL_WEIGHT_SCALE, NORMAL_WINDOW_SIZE, NORMAL_WINDOW_WEIGHTS

WINDOW_RADIUS = NORMAL_WINDOW_SIZE // 2
_OFFSETS = np.arange(-WINDOW_RADIUS, WINDOW_RADIUS + 1)
WINDOW_X0 = np.tile(_OFFSETS, (NORMAL_WINDOW_SIZE, 1))
"""M_x0 of eq. (3.11): the x (column) offset of each window entry."""
WINDOW_Y0 = WINDOW_X0.T.copy()
"""M_y0 of eq. (3.12): the y (row) offset of each window entry."""
_WEIGHTS = np.rint(NORMAL_WINDOW_WEIGHTS * NORMAL_WEIGHT_SCALE)  # integers: exact sums


def window_sum(mask: np.ndarray, col: int, row: int) -> tuple[float, float]:
    """(sum M_x, sum M_y) of eqs. (3.9)-(3.10) at one pixel, spelled out; pixels beyond the image
    count as background. In units of NORMAL_WEIGHT_SCALE."""
    height, width = mask.shape
    rows, cols = row + WINDOW_Y0, col + WINDOW_X0
    inside = (rows >= 0) & (rows < height) & (cols >= 0) & (cols < width)
    m_p = np.zeros(WINDOW_X0.shape)
    m_p[inside] = mask[rows[inside], cols[inside]]
    return float(np.sum(WINDOW_X0 * m_p * _WEIGHTS)), float(np.sum(WINDOW_Y0 * m_p * _WEIGHTS))


def window_sum_maps(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sum M_x, sum M_y) at every pixel of ``mask`` at once: a correlation of the mask with
    M_x0 o M_w and M_y0 o M_w (cv2.filter2D correlates; zeros beyond the border). float32 is exact
    here: every partial sum is an integer far below 2**24."""
    src = mask.astype(np.uint8)
    sums = [
        cv2.filter2D(src, cv2.CV_32F, (offset * _WEIGHTS).astype(np.float32), borderType=cv2.BORDER_CONSTANT)
        for offset in (WINDOW_X0, WINDOW_Y0)
    ]
    return sums[0], sums[1]


def unit_normals(sum_x, sum_y, fallback_x, fallback_y):
    """Eq. (3.8): N = normalize(-(sum M_x, sum M_y)). Where the window is symmetric (the sum is
    exactly zero, e.g. a one-pixel line) there is no normal; the fallback is used there."""
    length = np.hypot(sum_x, sum_y)
    defined = length > 0
    safe = np.where(defined, length, 1.0)
    return np.where(defined, -sum_x / safe, fallback_x), np.where(defined, -sum_y / safe, fallback_y)

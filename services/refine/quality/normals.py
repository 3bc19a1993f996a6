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
_WEIGHTED_OFFSETS = np.stack([(WINDOW_X0 * _WEIGHTS).ravel(), (WINDOW_Y0 * _WEIGHTS).ravel()], axis=1)  # (m*m, 2)

MAP_AREA_PER_PIXEL = 8
"""[choice] window_sums_at sums each window by itself (49 reads per pixel asked) unless the crop
around the asked pixels has at most this many pixels per asked pixel; then two filter2D maps over
the crop are cheaper (measured here: filter2D about 8x cheaper per pixel than a numpy gather of
one window entry). Both give the same integers."""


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


def window_box(cols: np.ndarray, rows: np.ndarray) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1), inclusive: the pixels the windows centred on (cols, rows) cover."""
    return (int(cols.min()) - WINDOW_RADIUS, int(rows.min()) - WINDOW_RADIUS,
            int(cols.max()) + WINDOW_RADIUS, int(rows.max()) + WINDOW_RADIUS)


def window_sums_at(image: np.ndarray, cols: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sum M_x, sum M_y) of eqs. (3.9)-(3.10) at the pixels (cols, rows) of a 0/nonzero image,
    as float64 (exact integers, equal to window_sum's). Reads only window_box(cols, rows), never
    a whole-image map: each window by itself, or maps over that box where they crowd it."""
    if cols.size == 0:
        return np.zeros(0), np.zeros(0)
    height, width = image.shape
    x0, y0, x1, y1 = window_box(cols, rows)
    inside = x0 >= 0 and y0 >= 0 and x1 < width and y1 < height
    if inside:
        box = image[y0 : y1 + 1, x0 : x1 + 1]
    else:  # a window crosses the image border: beyond it is background
        box = np.zeros((y1 - y0 + 1, x1 - x0 + 1), np.uint8)
        cx0, cy0, cx1, cy1 = max(x0, 0), max(y0, 0), min(x1, width - 1), min(y1, height - 1)
        box[cy0 - y0 : cy1 - y0 + 1, cx0 - x0 : cx1 - x0 + 1] = image[cy0 : cy1 + 1, cx0 : cx1 + 1]
    if box.size <= MAP_AREA_PER_PIXEL * cols.size:
        sum_x, sum_y = window_sum_maps(box != 0)
        return sum_x[rows - y0, cols - x0].astype(np.float64), sum_y[rows - y0, cols - x0].astype(np.float64)
    source = np.ascontiguousarray(image) if inside else box  # read in place: no copy of the box
    if inside:
        x0 = y0 = 0
    stride = source.shape[1]
    centre = (rows - y0) * stride + (cols - x0)
    windows = source.ravel()[centre.ravel()[:, None] + (WINDOW_Y0 * stride + WINDOW_X0).ravel()] != 0  # (P, m*m)
    sums = windows @ _WEIGHTED_OFFSETS
    return sums[:, 0].reshape(cols.shape), sums[:, 1].reshape(cols.shape)


def unit_normals(sum_x, sum_y, fallback_x, fallback_y):
    """Eq. (3.8): N = normalize(-(sum M_x, sum M_y)). Where the window is symmetric (the sum is
    exactly zero, e.g. a one-pixel line) there is no normal; the fallback is used there."""
    length = np.hypot(sum_x, sum_y)
    defined = length > 0
    safe = np.where(defined, length, 1.0)
    return np.where(defined, -sum_x / safe, fallback_x), np.where(defined, -sum_y / safe, fallback_y)

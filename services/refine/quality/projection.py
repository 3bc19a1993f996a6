"""The gripper projection of sec. 3.1.1: grasp lines in image pixels.

Frames. Image: x = column, y = row (pixel (row, col) is centred on (x, y) = (col, row)).
Projected-gripper frame {G}: origin at the pose centre (x, y); its x axis is the closing direction
(cos theta, sin theta) in the image, theta measured from the image +x axis towards +y; its y axis
(-sin theta, cos theta) runs along the finger width. A point (dr, dw) of {G} lies at
(x, y) + R(theta) (dr, dw) in the image.

Both the batch and the reference path take every coordinate from these functions, so they see
the same pixels to the bit.
"""
from __future__ import annotations

import math

import numpy as np


def line_offsets_px(finger_width_px: float, n_lines: int) -> np.ndarray:
    """(n,) dw_i of eq. (3.3): the {G} y coordinate of grasp line i = 1..n, increasing with i.

    One line (n = 1) sits on the centre; eq. (3.3) divides by n - 1 there.
    """
    if n_lines == 1:
        return np.zeros(1)
    i = np.arange(1, n_lines + 1)
    return finger_width_px * (2 * i - n_lines - 1) / (2 * (n_lines - 1))


def closing_offsets_px(open_width_px: float) -> np.ndarray:
    """(J + 1,) dr_j: the {G} x coordinates of the points on a grasp line, from the left finger
    (-r/2) to the right finger (+r/2), J = ceil(r) steps of at most one pixel (sec. 3.1.1)."""
    n_steps = max(1, math.ceil(open_width_px))
    return -open_width_px / 2 + np.arange(n_steps + 1) * (open_width_px / n_steps)


def coarse_step(n_steps: int) -> int:
    """d_step of the coarse intersection search, in points: sqrt of the search length, the
    minimiser of the search count N_max = r / d_step + d_step - 1 (eqs. 3.5, 3.6)."""
    return max(1, round(math.sqrt(n_steps)))


def pose_directions(theta_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cos theta, sin theta) for all poses of a call at once (one array op, so both paths get
    identical values)."""
    return np.cos(theta_rad), np.sin(theta_rad)


def line_origins(x, y, cos_t, sin_t, dw):
    """Image point of {G} (0, dw): the centre of a grasp line. First half of eqs. (3.1), (3.2)."""
    return x - dw * sin_t, y + dw * cos_t


def points_on_lines(origin_x, origin_y, cos_t, sin_t, dr):
    """Image point dr along the closing direction from a line centre. Second half of eqs. (3.1),
    (3.2): P_ij = (x - dw_i sin theta + dr_j cos theta, y + dw_i cos theta + dr_j sin theta).

    Eq. (3.2) of the dissertation repeats the x form; this is the rotation it means (DESIGN.md).
    """
    return origin_x + dr * cos_t, origin_y + dr * sin_t


def to_gripper_frame(vx, vy, cos_t, sin_t):
    """Image vector (vx, vy) in {G} coordinates: R(theta)^T v."""
    return vx * cos_t + vy * sin_t, vy * cos_t - vx * sin_t


def reach_px(open_width_px: float, finger_width_px: float) -> int:
    """Whole pixels from a pose centre to the farthest pixel any of its grasp points can round to."""
    return math.ceil(math.hypot(open_width_px / 2, finger_width_px / 2)) + 1

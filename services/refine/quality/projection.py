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

from services.core.gripper import GRIPPER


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


def finger_steps(open_width_px: float, finger_thickness_px: float) -> int:
    """T: the points a finger's thickness covers beyond its grasp line's end, at the line's own
    spacing r / J (so the finger's outer face lies T steps out: its thickness rounded up)."""
    n_steps = max(1, math.ceil(open_width_px))
    return math.ceil(finger_thickness_px * n_steps / open_width_px - 1e-9)


def swept_offsets_px(open_width_px: float, finger_thickness_px: float) -> tuple[np.ndarray, int]:
    """(dr, T): the {G} x coordinates the search reads on every grasp line, from the left finger's
    outer face to the right one's, spaced like closing_offsets_px; dr[T] = -r/2 and dr[-T - 1] =
    +r/2 are the line's ends (the fingers' inner faces), dr[:T + 1] and dr[-T - 1:] lie under the
    fingers (the thickness swept for the collision indicator)."""
    inner = closing_offsets_px(open_width_px)
    n_steps = len(inner) - 1
    steps = finger_steps(open_width_px, finger_thickness_px)
    j = np.arange(-steps, n_steps + steps + 1)
    return -open_width_px / 2 + j * (open_width_px / n_steps), steps


def default_finger_thickness_px(open_width_px: float) -> float:
    """The finger thickness (pad plus link along {G} x, services/core/gripper.py) at the inputs'
    scale: r is the projected stroke, so one metre is r / stroke pixels."""
    return open_width_px * GRIPPER.finger_thickness_m / GRIPPER.stroke_m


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


def sample_points(origin_x, origin_y, cos_t, sin_t, dr, out=None):
    """The image points the search reads, in float32: origin + dr * (cos, sin), every operand
    rounded to float32 first, one multiply and one add per coordinate. The batch path (through
    cv2.remap) and the reference compute these same IEEE operations, so both read the same pixel:
    the nearest one, ties to even (np.rint and OpenCV's INTER_NEAREST agree). ``out``: an optional
    pair of float32 arrays of the broadcast shape to write into (the batch path reuses them)."""
    f32 = np.float32
    dr = np.asarray(dr, f32)
    x_out, y_out = out if out is not None else (None, None)
    return (np.add(np.asarray(origin_x, f32), dr * np.asarray(cos_t, f32), out=x_out),
            np.add(np.asarray(origin_y, f32), dr * np.asarray(sin_t, f32), out=y_out))


def to_gripper_frame(vx, vy, cos_t, sin_t):
    """Image vector (vx, vy) in {G} coordinates: R(theta)^T v."""
    return vx * cos_t + vy * sin_t, vy * cos_t - vx * sin_t


def reach_px(open_width_px: float, finger_width_px: float, finger_thickness_px: float = 0.0) -> int:
    """Whole pixels from a pose centre to the farthest pixel any point the search reads (grasp
    lines and the fingers' swept thickness) can round to."""
    dr = swept_offsets_px(open_width_px, finger_thickness_px)[0][-1]
    return math.ceil(math.hypot(dr, finger_width_px / 2)) + 1

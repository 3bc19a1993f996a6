"""Pre-grasp mode of the assisted velocity control (dissertation sec. 7.2, before Fig. 7.4).

The selected pixel is de-projected with the camera intrinsics and its depth to the object point in
the base frame B; the pre-grasp pose is PREGRASP_DISTANCE_M (0.1 m) away from it, "top-down or side
depending on where the selected object point is. (If other object points are above the selected
point, use side grasp as default; otherwise, use top-down grasp.)"

How "other object points lie above the selected point" is tested (:func:`points_above`): a scene
point lies above the selected point p when its horizontal distance to p (in B's x-y plane) is below
ABOVE_RADIUS_M (52.5 mm: the cylinder an open 2F-85 sweeps coming straight down on p) and it is
more than ABOVE_MARGIN_M (2 cm) higher than p. The grasp is a side grasp when at least
ABOVE_MIN_POINTS (10) points lie above. The scene points are every valid depth pixel of the same
image, de-projected to B (or only the pixels of an object mask, when a segmentation exists): in
path b2 of Fig. 7.1 nothing has segmented the object, and whatever is in that cylinder would be
hit by a top-down approach whichever object it belongs to.

Both pre-grasp poses put G on the virtual sphere of the grasp-direction mode with z_G at the
point and x_G = O_y = (-sin alpha, cos alpha, 0), horizontal and across the vertical plane through
B's z axis and the point:
  top-down: z_G = -B_z, G 0.1 m above p; sphere coordinates phi = 180 deg, theta = gamma (30 deg);
  side:     z_G horizontal, pointing from the base's z axis out through p, G 0.1 m before p (on the
            base's side); phi = 180 deg, theta = 90 deg + gamma; y_G = B_z (up).
The side pose is eq. (7.11)'s frame exactly; top-down is where eq. (7.11) is 0/0 and the pose
takes its limit from the side of the base, so tilting from top-down towards the side grasp (c2 in
the direction mode) never flips the gripper.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Literal

import numpy as np

from services.core.arm import PREGRASP_DISTANCE_M  # the arm's default; the motion service passes its setting

from .checks import AssistedInputError, check_point, check_pose
from .params import ABOVE_MARGIN_M, ABOVE_MIN_POINTS, ABOVE_RADIUS_M, DEPTH_WINDOW_PX, MIN_HORIZONTAL_DISTANCE_M

Approach = Literal["top-down", "side"]


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class PregraspTarget:
    """What the pre-grasp mode moves to: the selected object point (the virtual sphere's centre) and
    the pre-grasp pose, both in B."""

    point_base_m: np.ndarray      # (3,)
    T_base_pregrasp: np.ndarray   # (4, 4) T_base_gripper at the pre-grasp pose
    approach: Approach
    n_points_above: int           # scene points found above the selected point


def _check_camera(depth_m: object, K_px: object, T_base_cam: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2 or depth.size == 0:
        raise AssistedInputError("depth_m", f"shape {depth.shape}", "must be a non-empty (H, W) depth image in metres")
    K = np.asarray(K_px, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise AssistedInputError("K_px", K.tolist() if K.size <= 9 else f"shape {K.shape}",
                                 "must be a finite 3x3 camera matrix with fx, fy > 0")
    return depth, K, check_pose(T_base_cam, "T_base_cam")


def _valid(depth: np.ndarray) -> np.ndarray:
    return np.isfinite(depth) & (depth > 0)


def deproject_pixel(u_px: float, v_px: float, depth_m: object, K_px: object, T_base_cam: object) -> np.ndarray:
    """The point in B seen at pixel (u = column, v = row) of the depth image (camera frame C: x right,
    y down, z forward; depth is z-depth). A pixel without a reading takes the median of the valid
    depths in the DEPTH_WINDOW_PX window around it."""
    depth, K, T = _check_camera(depth_m, K_px, T_base_cam)
    h, w = depth.shape
    if not all(isinstance(a, numbers.Real) and not isinstance(a, bool) and math.isfinite(a) for a in (u_px, v_px)) \
            or not (-0.5 <= u_px < w - 0.5 and -0.5 <= v_px < h - 0.5):
        raise AssistedInputError("pixel", (u_px, v_px), f"must be two finite numbers inside the {w} x {h} image")
    col, row = int(round(u_px)), int(round(v_px))
    z = float(depth[row, col])
    if not (math.isfinite(z) and z > 0):
        k = DEPTH_WINDOW_PX // 2
        window = depth[max(row - k, 0):row + k + 1, max(col - k, 0):col + k + 1]
        good = window[_valid(window)]
        if good.size == 0:
            raise AssistedInputError("pixel", (u_px, v_px), f"has no depth reading within {DEPTH_WINDOW_PX} x "
                                     f"{DEPTH_WINDOW_PX} px; select a point the camera sees")
        z = float(np.median(good))
    p_C = np.array([(u_px - K[0, 2]) * z / K[0, 0], (v_px - K[1, 2]) * z / K[1, 1], z])
    return T[:3, :3] @ p_C + T[:3, 3]


def deproject_image(depth_m: object, K_px: object, T_base_cam: object, mask: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) points in B of every valid depth pixel (inside ``mask`` when given)."""
    depth, K, T = _check_camera(depth_m, K_px, T_base_cam)
    valid = _valid(depth)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != depth.shape:
            raise AssistedInputError("mask", f"shape {mask.shape}", f"must have the depth image's shape {depth.shape}")
        valid &= mask.astype(bool)
    rows, cols = np.nonzero(valid)
    z = depth[rows, cols]
    p_C = np.column_stack(((cols - K[0, 2]) * z / K[0, 0], (rows - K[1, 2]) * z / K[1, 1], z))
    return p_C @ T[:3, :3].T + T[:3, 3]


def points_above(point_base_m: object, cloud_base_m: object) -> np.ndarray:
    """Boolean mask of the (N, 3) cloud points that lie above the selected point: within
    ABOVE_RADIUS_M of it horizontally and more than ABOVE_MARGIN_M higher (B's z is up)."""
    p = check_point(point_base_m, "point_base_m")
    cloud = np.asarray(cloud_base_m, dtype=np.float64).reshape(-1, 3)
    horizontal_m = np.linalg.norm(cloud[:, :2] - p[:2], axis=1)
    return (horizontal_m < ABOVE_RADIUS_M) & (cloud[:, 2] > p[2] + ABOVE_MARGIN_M)


def pregrasp_pose(point_base_m: object, approach: Approach, distance_m: float = PREGRASP_DISTANCE_M) -> np.ndarray:
    """T_base_gripper ``distance_m`` from the object point, top-down or side (module docstring)."""
    p = check_point(point_base_m, "point_base_m")
    horizontal_m = float(np.hypot(p[0], p[1]))
    if horizontal_m < MIN_HORIZONTAL_DISTANCE_M:
        raise AssistedInputError("point_base_m", p.tolist(), f"must be at least {MIN_HORIZONTAL_DISTANCE_M} m "
                                 "from the base's z axis")
    ca, sa = p[0] / horizontal_m, p[1] / horizontal_m  # eq. (7.7)
    x = np.array([-sa, ca, 0.0])                       # O_y: horizontal, across the vertical plane base-point
    if approach == "top-down":
        z = np.array([0.0, 0.0, -1.0])
    elif approach == "side":
        z = np.array([ca, sa, 0.0])
    else:
        raise AssistedInputError("approach", repr(approach), "must be 'top-down' or 'side'")
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = p - distance_m * z
    return T


def pregrasp_target(u_px: float, v_px: float, depth_m: object, K_px: object, T_base_cam: object, *,
                    mask: np.ndarray | None = None, distance_m: float = PREGRASP_DISTANCE_M) -> PregraspTarget:
    """The pre-grasp mode's work on a selected pixel: de-project it, decide top-down or side by
    :func:`points_above` on the same image, and place the pre-grasp pose."""
    point = deproject_pixel(u_px, v_px, depth_m, K_px, T_base_cam)
    n_above = int(np.count_nonzero(points_above(point, deproject_image(depth_m, K_px, T_base_cam, mask))))
    approach: Approach = "side" if n_above >= ABOVE_MIN_POINTS else "top-down"
    point.setflags(write=False)
    T = pregrasp_pose(point, approach, distance_m)
    T.setflags(write=False)
    return PregraspTarget(point, T, approach, n_above)

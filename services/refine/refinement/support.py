"""The support the object stands on (tabletop assumption): the fitted plane stands for the table.

The support plane is fitted to the scene (``services.core.support``, RANSAC refitted to its inliers,
facing up in B). Scene points within its band are the table itself and leave the clouds the stages
test (:func:`off_support`): the plane replaces them. The depth refinement stops the lowest gripper
box ``support_clearance_m`` above it (:func:`depth_to_support_m`), and a pose whose boxes reach more
than ``support_tolerance_m`` below it is in collision (:func:`below_support_m`). So the table counts
where the camera saw none of it (under the object, in its shadow), and a noisy table point sticking
up 2-3 mm no longer holds the fingertips off a 3 mm spoon handle (issue 13, defect 4).
No plane, or an object not standing above it: the scene's points are all the stages have.

The object's own sides the cameras did not see are filled in likewise (:func:`hidden_object_points`):
an object right under the view poses is seen as its top face alone, and a finger refined through its
unseen side pushes it away (issue 13, defect 8).
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from services.core.collision import gripper_boxes, lowest_point_m
from services.core.gripper import GRIPPER, Gripper2F85
from services.core.support import UP_BASE, PlaneFitParams, SupportPlane, fit_support_plane

from .params import HIDDEN_SIDE_CELL_M, HIDDEN_SIDE_MIN_M, SUPPORT_DISTANCE_M


def object_support(scene: np.ndarray, obj: np.ndarray) -> SupportPlane | None:
    """The plane (in B) the object stands on: the scene's largest upward plane not above the object's
    centre, with the object above it (a 3 mm spoon too: most of its points lie inside the band).
    ``scene`` should not hold the object's own points: a thin object's would tilt the fit."""
    plane = fit_support_plane(scene, distance_m=SUPPORT_DISTANCE_M, up=UP_BASE, near_point=obj.mean(axis=0)) \
        if len(scene) else None
    return plane if plane is not None and stands_on(obj, plane) else None


def stands_on(obj: np.ndarray, plane: SupportPlane) -> bool:
    """Whether the object's points stand on the plane: their median height above it is positive."""
    return bool(np.median(plane.height_m(obj)) > 0.0)


def given_support_problem(obj: np.ndarray, plane: SupportPlane) -> str | None:
    """Why a support plane the caller gave cannot be the object's (None when it can): it must face
    up as the refinement's own fit does (within ``PlaneFitParams.max_tilt_deg`` of base +z), and
    the object must stand on it."""
    limit_deg = PlaneFitParams().max_tilt_deg
    tilt_deg = float(np.degrees(np.arccos(np.clip(plane.normal @ UP_BASE, -1.0, 1.0))))
    if tilt_deg > limit_deg:
        return f"the given support plane is tilted {tilt_deg:.1f} deg from base +z (at most {limit_deg:g})"
    if not stands_on(obj, plane):
        return "the object's points do not stand on the given support plane (their median height above it is not positive)"
    return None


def off_support(points: np.ndarray, plane: SupportPlane | None) -> np.ndarray:
    """The points that are not the support: higher than its band (everything without a plane)."""
    if plane is None or len(points) == 0:
        return points
    return points[plane.height_m(points) > SUPPORT_DISTANCE_M]


def below_support_m(T_base_grasp: np.ndarray, plane: SupportPlane | None, gripper: Gripper2F85 = GRIPPER) -> float:
    """How far the pose's finger, housing and forearm boxes reach below the support (0 when they do not)."""
    if plane is None:
        return 0.0
    return max(0.0, -_lowest_m(T_base_grasp, plane, gripper))


def depth_to_support_m(T_base_grasp: np.ndarray, plane: SupportPlane | None, clearance_m: float,
                       gripper: Gripper2F85 = GRIPPER) -> float:
    """The largest dz along the pose's approach (G's z) that keeps every gripper box ``clearance_m``
    above the support; inf when moving along the approach does not lower the boxes (or no plane)."""
    if plane is None:
        return float("inf")
    descent = -float(plane.normal @ T_base_grasp[:3, 2])   # height lost per metre along the approach
    if descent <= 1e-3:                                  # level (within 0.06 deg): no limit
        return float("inf")
    return (_lowest_m(T_base_grasp, plane, gripper) - clearance_m) / descent


def _lowest_m(T_base_grasp: np.ndarray, plane: SupportPlane, gripper: Gripper2F85) -> float:
    return float(lowest_point_m(T_base_grasp, gripper_boxes(gripper=gripper), normal=plane.normal,
                                offset_m=plane.offset_m)[0])


def hidden_object_points(obj: np.ndarray, plane: SupportPlane | None) -> np.ndarray:
    """(K, 3) points in B on the object's sides where the cameras, looking down, saw none (tabletop
    assumption, as in the detector's height map: what stands on the support is solid from the
    lowest point seen down to the support). On a grid of HIDDEN_SIDE_CELL_M cells over the support,
    each cell holds the highest and the lowest object point seen in it; wherever a cell is higher
    than a neighbour (or has none), the wall between them is filled in from the neighbour's top up
    to the lowest point seen in or beside the cell, where that stretch is longer than
    HIDDEN_SIDE_MIN_M. A side the cloud shows (points down to the table) gets nothing; a box seen
    only from above gets its four sides."""
    if plane is None or len(obj) == 0:
        return np.zeros((0, 3))
    h = np.maximum(plane.height_m(obj), 0.0)
    cell = HIDDEN_SIDE_CELL_M
    ij = np.floor(obj[:, :2] / cell).astype(np.int64)
    origin = ij.min(axis=0) - 2                     # free cells on every side: walls have neighbours
    shape = tuple(ij.max(axis=0) - origin + 3)
    index = tuple((ij - origin).T)
    top = np.zeros(shape)
    np.maximum.at(top, index, h)
    low = np.full(shape, np.inf)
    np.minimum.at(low, index, h)
    top = ndimage.grey_closing(top, size=(3, 3))   # a cell the sparse cloud left empty is no hole
    top[[0, -1], :] = top[:, [0, -1]] = 0.0         # the border ring stays free
    # The lowest point seen in or beside a cell: a side sampled sparsely is still a side seen.
    low = ndimage.minimum_filter(low, size=(3, 3), mode="constant", cval=np.inf)
    low = np.minimum(low, top)                      # a cell seen empty: as if seen at its top only
    i, j = np.nonzero(top > SUPPORT_DISTANCE_M)
    n, d = plane.normal, plane.offset_m
    out = []
    for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        bottom = top[i + di, j + dj]
        drop = low[i, j] - bottom                   # the unseen stretch of the wall
        wall = drop > HIDDEN_SIDE_MIN_M
        n_pts = np.ceil(drop[wall] / cell).astype(np.int64)
        k = np.arange(n_pts.sum()) - np.repeat(np.cumsum(n_pts) - n_pts, n_pts)   # 0..n-1 per wall cell
        height = np.repeat(bottom[wall], n_pts) + k * np.repeat(drop[wall] / n_pts, n_pts)
        xy = (np.column_stack([i[wall], j[wall]]) + origin + 0.5 + 0.5 * np.array([di, dj])) * cell
        xy = np.repeat(xy, n_pts, axis=0)
        z_support = -(xy @ n[:2] + d) / n[2]        # the support under the wall point
        out.append(np.column_stack([xy, z_support + height / n[2]]))
    return np.concatenate(out)

"""The table the camera cannot see: filled in below and beside the object (tabletop assumption).

The hand camera looks down on the object, so the fused cloud has no table under it and little in
its shadow, exactly where an angled or rolled finger goes down. The depth limits of sec. 6.3
(ROI-2/3) and the collision boxes only stop at points that exist; without these a finger passes
into the table. The support plane is fitted to the scene (RANSAC, facing up in B), and wherever a
grid cell within SUPPORT_FILL_MARGIN_M of the object's footprint has no observed support point in
it or its 8 neighbours, a point is added on the plane. No plane, or an object not standing above it: nothing is added.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from services.core.collision import gripper_boxes, lowest_point_m
from services.core.gripper import GRIPPER, Gripper2F85
from services.core.support import UP_BASE, SupportPlane, fit_support_plane

from .params import SUPPORT_DISTANCE_M, SUPPORT_FILL_MARGIN_M, SUPPORT_FILL_SPACING_M


def object_support(scene: np.ndarray, obj: np.ndarray) -> SupportPlane | None:
    """The plane (in B) the object stands on: the scene's largest upward plane not above the object's
    centre, with the object above it."""
    plane = fit_support_plane(scene, distance_m=SUPPORT_DISTANCE_M, up=UP_BASE, near_point=obj.mean(axis=0)) \
        if len(scene) else None
    if plane is None or np.median(plane.height_m(obj)) <= SUPPORT_DISTANCE_M:
        return None
    return plane


def below_support_m(T_base_grasp: np.ndarray, plane: SupportPlane | None, gripper: Gripper2F85 = GRIPPER) -> float:
    """How far the pose's finger, housing and forearm boxes reach below the support (0 when they do not)."""
    if plane is None:
        return 0.0
    lowest = lowest_point_m(T_base_grasp, gripper_boxes(gripper=gripper), normal=plane.normal, offset_m=plane.offset_m)
    return max(0.0, -float(lowest[0]))


def hidden_support_points(scene: np.ndarray, obj: np.ndarray, plane: SupportPlane | None) -> np.ndarray:
    """(K, 3) points in B on the support ``plane`` where the scene shows none, around the object."""
    if plane is None:
        return np.zeros((0, 3))
    lo = obj[:, :2].min(axis=0) - SUPPORT_FILL_MARGIN_M
    hi = obj[:, :2].max(axis=0) + SUPPORT_FILL_MARGIN_M
    shape = np.ceil((hi - lo) / SUPPORT_FILL_SPACING_M).astype(int) + 1
    seen = np.zeros(shape, bool)
    on_plane = scene[np.abs(plane.height_m(scene)) <= SUPPORT_DISTANCE_M]
    cells = np.floor((on_plane[:, :2] - lo) / SUPPORT_FILL_SPACING_M + 0.5).astype(int)
    inside = np.all((cells >= 0) & (cells < shape), axis=1)
    seen[tuple(cells[inside].T)] = True
    seen = ndimage.binary_dilation(seen, np.ones((3, 3), bool))   # a sparser cloud leaves no false holes
    i, j = np.nonzero(~seen)
    xy = lo + np.column_stack([i, j]) * SUPPORT_FILL_SPACING_M
    n, d = plane.normal, plane.offset_m
    z = -(xy @ n[:2] + d) / n[2]                   # on the plane: n . p + d = 0
    return np.column_stack([xy, z])

"""The support the object stands on (tabletop assumption): the fitted plane stands for the table.

The support plane is fitted to the scene (``services.core.support``, RANSAC refitted to its inliers,
facing up in B). Scene points within its band are the table itself and leave the clouds the stages
test (:func:`off_support`): the plane replaces them. The depth refinement stops the lowest gripper
box ``support_clearance_m`` above it (:func:`depth_to_support_m`), and a pose whose boxes reach more
than ``support_tolerance_m`` below it is in collision (:func:`below_support_m`). So the table counts
where the camera saw none of it (under the object, in its shadow), and a noisy table point sticking
up 2-3 mm no longer holds the fingertips off a 3 mm spoon handle (issue 13, defect 4).
No plane, or an object not standing above it: the scene's points are all the stages have.
"""
from __future__ import annotations

import numpy as np

from services.core.collision import gripper_boxes, lowest_point_m
from services.core.gripper import GRIPPER, Gripper2F85
from services.core.support import UP_BASE, SupportPlane, fit_support_plane

from .params import SUPPORT_DISTANCE_M


def object_support(scene: np.ndarray, obj: np.ndarray) -> SupportPlane | None:
    """The plane (in B) the object stands on: the scene's largest upward plane not above the object's
    centre, with the object above it (a 3 mm spoon too: most of its points lie inside the band).
    ``scene`` should not hold the object's own points: a thin object's would tilt the fit."""
    plane = fit_support_plane(scene, distance_m=SUPPORT_DISTANCE_M, up=UP_BASE, near_point=obj.mean(axis=0)) \
        if len(scene) else None
    if plane is None or np.median(plane.height_m(obj)) <= 0.0:
        return None
    return plane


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

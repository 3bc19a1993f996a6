"""Grasp depth refinement (dissertation sec. 6.3): dz along the approach, eqs. (6.21)-(6.30).

oz_min is the nearest object point between the fingers (ROI-1, eq. 6.25); oz_min23 the nearest
point in the fingers' paths beside them (ROI-2 and ROI-3, eqs. 6.26-6.27). ROI-1 holds the object
cloud; ROI-2/3 hold the object and the scene, because what a fingertip hits there is mostly the
table or a neighbour ("the object behind the grasped object", Fig. 6.10 b).

    dz_min     = oz_min - g_fz            (6.22)  fingertips reach the object
    dz_desired = dz_min + d_gd            (6.23)  and go d_gd past its nearest point
    dz_max1    = oz_min + g_pz            (6.28)  the palm reaches it
    dz_max2    = oz_min23 - g_fz          (6.29)  a fingertip reaches something beside the object
    dz         = min(dz_desired, min(dz_max1, dz_max2))   (6.24), (6.21)

A negative dz raises the gripper. Both limits keep ``RefinementParams.depth_clearance_m`` [choice] off the points.
ROI-1 starts at the palm; if object points lie inside the gripper housing (the palm is already in
the object), their nearest z is taken as oz_min [choice] so that a single pass clears the palm.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.core.gripper import GRIPPER, Box, Gripper2F85

from .geometry import to_frame, translation
from .params import DEFAULT_PARAMS, RefinementParams


@dataclass(frozen=True)
class DepthResult:
    T_base_grasp: np.ndarray
    """^B T_DP = ^B T_PC ^PC T_DP (eq. 6.30)."""
    dz_m: float
    oz_min_m: float
    """NaN when ROI-1 holds no object point (then dz = 0)."""
    oz_min23_m: float
    """inf when ROI-2 and ROI-3 are empty."""
    dz_min_m: float
    dz_desired_m: float
    dz_max1_m: float
    dz_max2_m: float

    @property
    def no_depth_data(self) -> bool:
        return bool(np.isnan(self.oz_min_m))

    @property
    def limited(self) -> bool:
        """A collision limit stopped the fingers before d_gd past the object's nearest point."""
        return bool(self.dz_m < self.dz_desired_m - 1e-12)

    @property
    def shallow(self) -> bool:
        """The fingertips do not even reach the object's nearest point: an empty grasp."""
        return bool(self.dz_m < self.dz_min_m)


def depth_rois(gripper: Gripper2F85, oz_min_m: float) -> tuple[Box, Box, Box]:
    """V_droi1, V_droi2, V_droi3 of eqs. (6.25)-(6.27)."""
    w, h = gripper.grasp_region_width_m / 2, gripper.grasp_region_height_m / 2
    g_fw, g_fl, g_pz = gripper.finger_thickness_m, gripper.finger_length_m, gripper.palm_z_m
    roi1 = Box((-w, -h, -g_pz), (w, h, 2 * g_fl))
    z_top = oz_min_m + g_fl
    roi2 = Box((w, -h, -g_pz), (w + g_fw, h, z_top))
    roi3 = Box((-w - g_fw, -h, -g_pz), (-w, h, z_top))
    return roi1, roi2, roi3


def refine_depth(T_base_grasp: np.ndarray, object_points_base: np.ndarray, scene_points_base: np.ndarray,
                 gripper: Gripper2F85 = GRIPPER, params: RefinementParams = DEFAULT_PARAMS) -> DepthResult:
    """dz of eq. (6.24) and the deepened (or raised) pose."""
    g_fz, g_pz, d_gd = gripper.fingertip_z_m, gripper.palm_z_m, gripper.desired_grasp_depth_m
    T = np.array(T_base_grasp, dtype=np.float64)
    obj = to_frame(T, object_points_base)
    roi1 = depth_rois(gripper, 0.0)[0]
    z_ahead = obj[roi1.contains(obj), 2]
    z_palm = obj[gripper.housing_box().contains(obj), 2]
    z_near = np.concatenate([z_ahead, z_palm])
    if z_near.size == 0:
        nan = float("nan")
        return DepthResult(T, 0.0, nan, float("inf"), nan, nan, nan, nan)
    oz_min = float(z_near.min())
    _, roi2, roi3 = depth_rois(gripper, oz_min)
    beside = np.concatenate([obj, to_frame(T, scene_points_base)])
    beside = beside[Box(roi3.lo, roi2.hi).contains(beside)]  # both paths lie in this box
    in_paths = beside[roi2.contains(beside) | roi3.contains(beside), 2]
    oz_min23 = float(in_paths.min()) if in_paths.size else float("inf")

    dz_min = oz_min - g_fz  # (6.22)
    dz_desired = dz_min + d_gd  # (6.23)
    dz_max1 = oz_min + g_pz - params.depth_clearance_m  # (6.28)
    dz_max2 = oz_min23 - g_fz - params.depth_clearance_m  # (6.29)
    dz = min(dz_desired, min(dz_max1, dz_max2))  # (6.24), (6.21)
    return DepthResult(T @ translation(z_m=dz), dz, oz_min, oz_min23, dz_min, dz_desired, dz_max1, dz_max2)  # (6.30)

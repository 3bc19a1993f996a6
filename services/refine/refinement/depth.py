"""Grasp depth refinement (dissertation sec. 6.3): dz along the approach, eqs. (6.21)-(6.30).

oz_min is the nearest object point between the fingers (ROI-1, eq. 6.25); oz_min23 the nearest
point in the fingers' paths beside them (ROI-2 and ROI-3, eqs. 6.26-6.27). ROI-1 holds the object
cloud; ROI-2/3 hold the object and the scene, because what a fingertip hits there is mostly the
table or a neighbour ("the object behind the grasped object", Fig. 6.10 b).

    dz_min     = oz_min - g_fz            (6.22)  fingertips reach the object
    dz_desired = dz_min + d               (6.23)  and go d past its nearest point
    dz_max1    = oz_min + g_pz            (6.28)  the palm reaches it
    dz_max2    = oz_min23 - g_fz          (6.29)  a fingertip reaches something beside the object
    dz_max_s                                       a gripper box reaches the support plane
    dz         = min(dz_desired, min(dz_max1, dz_max2, dz_max_s))   (6.24), (6.21)

d is d_gd "picked based on the size of the target objects" (sec. 6.3) [choice]: at least d_gd, and
at least half the width of the object's section between the fingers plus
``RefinementParams.middle_margin_m``, so that the fingertips pass the middle of what they close on
(the axis of a can lying across them, the centre of a ball) and squeeze it into the hand, not out.
The width is that of the object points of ROI-1 within a finger length of oz_min.

A negative dz raises the gripper. dz_max1 and dz_max2 keep ``RefinementParams.depth_clearance_m``
[choice] off the points; when the support plane is given, the table's own points are not among them
(``support.off_support``) and dz_max_s keeps ``support_clearance_m`` off the plane instead: the plane
is fitted to thousands of points, the nearest noisy table point is 2-3 mm off it (issue 13, defect 4).
ROI-1 starts at the palm; if object points lie inside the gripper housing (the palm is already in
the object), their nearest z is taken as oz_min [choice] so that a single pass clears the palm.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.core.gripper import GRIPPER, Box, Gripper2F85
from services.core.support import SupportPlane

from .geometry import to_frame, translation
from .params import DEFAULT_PARAMS, SUPPORT_BACKOFF_MAX_M, RefinementParams
from .support import depth_to_support_m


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
    dz_max_support_m: float = float("inf")
    """The deepest dz that keeps the gripper ``support_clearance_m`` above the support plane (inf: none)."""
    grasp_depth_m: float = float("nan")
    """d of eq. (6.23): how far past oz_min the fingertips should go (d_gd, or more for a wide section)."""
    section_width_m: float = float("nan")
    """Width along x of the object's section between the fingers (ROI-1, a finger length from oz_min)."""

    @property
    def no_depth_data(self) -> bool:
        return bool(np.isnan(self.oz_min_m))

    @property
    def limited(self) -> bool:
        """A collision limit (palm, fingertips or the support) stopped the fingers before d past the nearest point."""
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
                 gripper: Gripper2F85 = GRIPPER, params: RefinementParams = DEFAULT_PARAMS,
                 support: SupportPlane | None = None) -> DepthResult:
    """dz of eq. (6.24) and the deepened (or raised) pose. ``scene_points_base``: what a fingertip may
    hit beside the object; without the support's own points when ``support`` is given."""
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
    section = obj[roi1.contains(obj) & (obj[:, 2] <= oz_min + gripper.finger_length_m), 0]
    width = float(np.ptp(section)) if section.size else 0.0
    depth = max(d_gd, width / 2 + params.middle_margin_m)
    _, roi2, roi3 = depth_rois(gripper, oz_min)
    beside = np.concatenate([obj, to_frame(T, scene_points_base)])
    beside = beside[Box(roi3.lo, roi2.hi).contains(beside)]  # both paths lie in this box
    in_paths = beside[roi2.contains(beside) | roi3.contains(beside), 2]
    oz_min23 = float(in_paths.min()) if in_paths.size else float("inf")

    dz_min = oz_min - g_fz  # (6.22)
    dz_desired = dz_min + depth  # (6.23)
    dz_max1 = oz_min + g_pz - params.depth_clearance_m  # (6.28)
    dz_max2 = oz_min23 - g_fz - params.depth_clearance_m  # (6.29)
    dz_max_s = max(depth_to_support_m(T, support, params.support_clearance_m, gripper), -SUPPORT_BACKOFF_MAX_M)
    dz = min(dz_desired, min(dz_max1, dz_max2, dz_max_s))  # (6.24), (6.21)
    return DepthResult(T @ translation(z_m=dz), dz, oz_min, oz_min23, dz_min, dz_desired, dz_max1, dz_max2,  # (6.30)
                       dz_max_s, depth, width)

"""The support plane an object stands on (the tabletop assumption of secs. 5.1 and 6.3).

The detector fits it in the camera frame to measure heights and complete the hidden sides of
objects; the refinement fits it in the base frame so that the table hidden under and beside the
object (the camera sees none of it there) still stops a finger.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import open3d as o3d

PLANE_FIT_MAX_POINTS = 20_000
"""[choice] RANSAC runs on a random subset this large: a table is found as well, 10x faster."""
PLANE_RANSAC_ITERATIONS = 200
"""[choice] open3d's default is 100. With 200, a table holding half the points is found with
probability 1 - (1 - 0.5^3)^200 > 0.999999 (one holding a fifth: 0.8)."""
SUPPORT_PLANE_TRIES = 3
"""[choice] planes tried (each time without the previous one's inliers) to find one facing up."""
SUPPORT_MAX_TILT_DEG = 20.0
"""[choice] given the up direction, the support's normal must be within this of it (a tabletop is
level; a box side or a wall is not)."""
MIN_SUPPORT_FRACTION = 0.1
"""[choice] a support plane holds at least this fraction of the cloud."""


@dataclass(frozen=True)
class SupportPlane:
    """height(p) = normal . p + offset_m, > 0 above the support, in the frame of the fitted points."""

    normal: np.ndarray
    offset_m: float
    inlier_fraction: float

    def height_m(self, points: np.ndarray) -> np.ndarray:
        return points @ self.normal + self.offset_m


def fit_support_plane(points: np.ndarray, *, distance_m: float, up: np.ndarray | None = None,
                      seed: int = 0) -> SupportPlane | None:
    """The largest plane of the cloud facing ``up`` (within SUPPORT_MAX_TILT_DEG), its normal along
    ``up``; without ``up``, the largest plane, its normal towards the frame's origin (the camera, in
    the camera frame). None if no such plane holds MIN_SUPPORT_FRACTION of the points."""
    rng = np.random.default_rng(seed)
    pts = points if len(points) <= PLANE_FIT_MAX_POINTS else \
        points[rng.choice(len(points), PLANE_FIT_MAX_POINTS, replace=False)]
    if len(pts) < 3:
        return None
    o3d.utility.random.seed(seed)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(pts, dtype=np.float64)))
    n_total = len(pts)
    for _ in range(SUPPORT_PLANE_TRIES):
        if len(cloud.points) < max(3, MIN_SUPPORT_FRACTION * n_total):
            return None
        (a, b, c, d), inliers = cloud.segment_plane(distance_m, 3, PLANE_RANSAC_ITERATIONS)
        fraction = len(inliers) / n_total
        if fraction < MIN_SUPPORT_FRACTION:
            return None
        normal = np.array([a, b, c]) / np.linalg.norm([a, b, c])
        offset = d / np.linalg.norm([a, b, c])
        flip = (normal @ up < 0) if up is not None else (offset < 0)
        if flip:
            normal, offset = -normal, -offset
        if up is None or normal @ up >= math.cos(math.radians(SUPPORT_MAX_TILT_DEG)):
            return SupportPlane(normal, float(offset), fraction)
        cloud = cloud.select_by_index(inliers, invert=True)
    return None

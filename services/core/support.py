"""The support plane an object stands on (the tabletop assumption of secs. 5.1 and 6.3).

The one plane fit of every service. Vision's segmentation fits it to a whole depth image in the
camera frame (what is on it is background) and its object cloud to the fused cloud around the click
in the base frame; the detector fits it in the camera frame near the click to measure heights and
complete the hidden sides of objects; the refinement fits it in the base frame so that the table
hidden under and beside the object (the camera sees none of it there) still stops a finger.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import open3d as o3d

UP_BASE = np.array([0.0, 0.0, 1.0])
"""The up direction in the base frame B (z up, DESIGN.md "Frames and units"): the gravity prior of a
fit in B; in the camera frame it is ``T_base_cam[2, :3]``."""


@dataclass(frozen=True)
class PlaneFitParams:
    """How the support plane is searched for (RANSAC, open3d's ``segment_plane``); each caller keeps its
    own set as a named setting (vision's whole-frame fit searches longer)."""

    max_points: int = 20_000
    """[choice] RANSAC runs on a random subset this large: a table is found as well, 10x faster."""
    ransac_iterations: int = 200
    """[choice] open3d's default is 100. With 200, a table holding half the points is found with
    probability 1 - (1 - 0.5^3)^200 > 0.999999 (one holding a fifth: 0.8)."""
    tries: int = 3
    """[choice] planes tried, largest first (each time without the previous one's inliers), until
    one faces up and lies under the near point."""
    max_tilt_deg: float = 20.0
    """[choice] given the up direction, the support's normal must be within this of it (a tabletop is
    level; a box side or a wall is not)."""
    min_fraction: float = 0.1
    """[choice] a support plane holds at least this fraction of the points searched."""
    min_points: int = 100
    """[choice] fewer points than this (after the near restriction) describe no table: RANSAC would
    fit its plane to a few points of noise."""

    def __post_init__(self):
        for name in ("max_points", "ransac_iterations", "tries", "min_points"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if self.min_points < 3 or self.max_points < self.min_points:
            raise ValueError(f"min_points must be >= 3 and max_points >= min_points, "
                             f"got {self.min_points!r} and {self.max_points!r}")
        if not 0.0 <= self.max_tilt_deg <= 90.0:
            raise ValueError(f"max_tilt_deg must be in [0, 90], got {self.max_tilt_deg!r}")
        if not 0.0 < self.min_fraction <= 1.0:
            raise ValueError(f"min_fraction must be in (0, 1], got {self.min_fraction!r}")


@dataclass(frozen=True)
class SupportPlane:
    """height(p) = normal . p + offset_m, > 0 above the support, in the frame of the fitted points."""

    normal: np.ndarray
    offset_m: float
    inlier_fraction: float
    """Share of the searched points (after the near restriction and subsampling) within the RANSAC band."""

    def height_m(self, points: np.ndarray) -> np.ndarray:
        return points @ self.normal + self.offset_m


def fit_support_plane(points: np.ndarray, *, distance_m: float, up: np.ndarray | None = None,
                      near_point: np.ndarray | None = None, near_radius_m: float = math.inf,
                      params: PlaneFitParams = PlaneFitParams(), seed: int = 0) -> SupportPlane | None:
    """The plane an object stands on: the largest plane (RANSAC, inlier band ``distance_m``) of the
    (N, 3) ``points`` that

    * faces ``up`` (the gravity prior: base z in the points' frame, ``T_base_cam[2, :3]`` in the
      camera frame), within ``params.max_tilt_deg``; its normal along ``up``. Without ``up``, any
      plane, its normal towards the frame's origin (the camera, in the camera frame);
    * given ``near_point`` (the clicked object), is fitted to the points within ``near_radius_m``
      of it only and does not lie above it (a shelf over the object is no support).

    None if no such plane holds ``params.min_fraction`` of the points searched."""
    if not (np.isfinite(distance_m) and distance_m > 0):
        raise ValueError(f"distance_m must be > 0, got {distance_m!r}")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if near_point is not None:
        near_point = np.asarray(near_point, dtype=np.float64)
        if near_radius_m < math.inf:
            pts = pts[np.sum((pts - near_point) ** 2, axis=1) <= near_radius_m ** 2]
    rng = np.random.default_rng(seed)
    if len(pts) > params.max_points:
        pts = pts[rng.choice(len(pts), params.max_points, replace=False)]
    if len(pts) < params.min_points:
        return None
    up = None if up is None else np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    cos_tilt = math.cos(math.radians(params.max_tilt_deg))
    o3d.utility.random.seed(seed)      # RANSAC draws: the same points give the same plane
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    n_total = len(pts)
    for _ in range(params.tries):
        if len(cloud.points) < max(3, params.min_fraction * n_total):
            return None
        (a, b, c, d), inliers = cloud.segment_plane(distance_m, 3, params.ransac_iterations)
        fraction = len(inliers) / n_total
        if fraction < params.min_fraction:
            return None
        norm = math.sqrt(a * a + b * b + c * c)
        normal, offset = np.array([a, b, c]) / norm, d / norm
        if (normal @ up < 0) if up is not None else (offset < 0):
            normal, offset = -normal, -offset
        faces_up = up is None or normal @ up >= cos_tilt
        under = near_point is None or normal @ near_point + offset >= -distance_m
        if faces_up and under:
            return SupportPlane(normal, float(offset), fraction)
        cloud = cloud.select_by_index(inliers, invert=True)   # a wall, a box side, a shelf: the next plane
    return None

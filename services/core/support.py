"""The support plane an object stands on (the tabletop assumption of secs. 5.1 and 6.3).

The one plane fit of every service. Vision's segmentation fits it to a whole depth image in the
camera frame (what is on it is background) and its object cloud to the fused cloud around the click
in the base frame; the detector fits it in the camera frame near the click to measure heights and
complete the hidden sides of objects; the refinement fits it in the base frame so that the table
hidden under and beside the object (the camera sees none of it there) still stops a finger.

Near a click, vision's segmentation and the detector fit the same plane with the same settings
(:func:`fit_support_under_click`, :data:`CLICK_PLANE_FIT`), so a mask and a height agree on what
the object stands on.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import open3d as o3d

UP_BASE = np.array([0.0, 0.0, 1.0])
"""The up direction in the base frame B (z up, DESIGN.md "Frames and units"): the gravity prior of a
fit in B; in the camera frame it is ``T_base_cam[2, :3]``."""


#: A camera pose equal to the identity to this tolerance is a placeholder, not a measurement.
PLACEHOLDER_POSE_TOLERANCE = 1e-9


def up_in_camera(T_base_cam: np.ndarray | None) -> np.ndarray | None:
    """The gravity prior in the camera frame C (base +z, ``T_base_cam[2, :3]``), or None when the
    camera pose is unknown: no pose (a recording without ``poses.json``, ``RGBD.T_base_cam`` None),
    or the identity, which recording tools write when they know no pose (it would put the optical
    axis along base +z, a camera at the base origin looking straight up: no mounting of ours)."""
    if T_base_cam is None:
        return None
    T = np.asarray(T_base_cam, dtype=np.float64)
    if np.allclose(T, np.eye(4), rtol=0.0, atol=PLACEHOLDER_POSE_TOLERANCE):
        return None
    return T[2, :3].copy()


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
    support_share: float = 0.5
    """[choice] near a point, a plane lower than the largest one but higher than it under the point
    (the table seen above a larger floor or bench) is the support when it holds at least this share
    of the largest's points: the table around an object holds a good part of the points near it,
    while the top of a low neighbour (a plate, a book, a box lying flat) holds less: 0.32 of the
    table's in the worst view of bench/vision.py's clutter. A lower plane more than twice the
    table's size within the search radius still wins."""
    parallel_deg: float = 5.0
    """[choice] ... and when it is parallel to the largest within this: level surfaces (table, bench,
    floor) are; a plane RANSAC lays across a large curved object or across two surfaces is not."""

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
        if not 0.0 < self.support_share <= 1.0:
            raise ValueError(f"support_share must be in (0, 1], got {self.support_share!r}")
        if not 0.0 <= self.parallel_deg <= 90.0:
            raise ValueError(f"parallel_deg must be in [0, 90], got {self.parallel_deg!r}")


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
    """The plane an object stands on: a plane (RANSAC, inlier band ``distance_m``) of the (N, 3)
    ``points`` that

    * faces ``up`` (the gravity prior: base z in the points' frame, :func:`up_in_camera` in the
      camera frame), within ``params.max_tilt_deg``; its normal along ``up``. Without ``up``, any
      plane, its normal towards the frame's origin (the camera, in the camera frame); near a point,
      the normal most of the planes found share then stands in for ``up`` (table, floor, bench and
      shelf are parallel; walls and box sides are not);
    * without ``near_point``: the largest such plane;
    * given ``near_point`` (the clicked object), is fitted to the points within ``near_radius_m``
      of it only, never lies above it (a shelf over the object is no support), and is the plane
      right under it: of the planes found (``params.tries``, largest first), the one with the point
      least high above it among those holding ``params.support_share`` of the largest's points,
      parallel to it and apart from it (the table, not the larger floor beneath it), except a plane
      through the point itself unless it is the largest (that is the clicked object's own top face;
      the largest through the point is the table clicked where nothing stands).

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
    planes = _planes(pts, distance_m, up, params, seed, stop_at_first=near_point is None)
    if near_point is None:
        return next((p for p in planes if up is None or p.normal @ up >= cos_tilt), None)
    if not planes:
        return None
    reference = up if up is not None else _shared_normal(planes, cos_tilt)
    height = {id(p): float(p.height_m(near_point)) for p in planes}
    candidates = [p for p in planes if p.normal @ reference >= cos_tilt and height[id(p)] >= -distance_m]
    if not candidates:
        return None
    largest = candidates[0]
    if abs(height[id(largest)]) <= distance_m:
        return largest                         # the click is on the largest plane: the bare support
    cos_parallel = math.cos(math.radians(params.parallel_deg))
    under = [p for p in candidates if height[id(p)] > distance_m and (p is largest or (
             p.inlier_fraction >= params.support_share * largest.inlier_fraction
             and p.normal @ largest.normal >= cos_parallel
             and abs(height[id(largest)] - height[id(p)]) > SEPARATE_BANDS * distance_m))]
    return min(under, key=lambda p: height[id(p)])


def _shared_normal(planes: list[SupportPlane], cos_tilt: float) -> np.ndarray:
    """The normal of the plane whose parallel planes (within the tilt) hold the most points: the
    up direction a scene's horizontal surfaces agree on when no gravity prior is known."""
    weight = [sum(q.inlier_fraction for q in planes if abs(p.normal @ q.normal) >= cos_tilt) for p in planes]
    return planes[int(np.argmax(weight))].normal


#: [choice] A plane lower than the largest is another surface only when it lies more than this many
#: inlier bands from it under the point: the largest's own noise beyond its band comes back from
#: RANSAC as a parallel sliver within two bands of it.
SEPARATE_BANDS = 3.0


def _planes(pts: np.ndarray, distance_m: float, up: np.ndarray | None, params: PlaneFitParams, seed: int,
            stop_at_first: bool) -> list[SupportPlane]:
    """Up to ``params.tries`` planes of ``pts``, largest first, each fitted without the previous ones'
    inliers and holding ``params.min_fraction`` of ``pts``; normals along ``up`` (or towards the origin).
    ``stop_at_first``: stop at the first facing ``up``."""
    cos_tilt = math.cos(math.radians(params.max_tilt_deg))
    o3d.utility.random.seed(seed)      # RANSAC draws: the same points give the same plane
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    n_total = len(pts)
    out: list[SupportPlane] = []
    for _ in range(params.tries):
        if len(cloud.points) < max(3, params.min_fraction * n_total):
            break
        (a, b, c, d), inliers = cloud.segment_plane(distance_m, 3, params.ransac_iterations)
        fraction = len(inliers) / n_total
        if fraction < params.min_fraction:
            break
        norm = math.sqrt(a * a + b * b + c * c)
        normal, offset = np.array([a, b, c]) / norm, d / norm
        if (normal @ up < 0) if up is not None else (offset < 0):
            normal, offset = -normal, -offset
        out.append(SupportPlane(normal, float(offset), fraction))
        if stop_at_first and (up is None or normal @ up >= cos_tilt):
            break
        cloud = cloud.select_by_index(inliers, invert=True)   # a wall, a box side, a shelf: the next plane
    return out


#: The plane fit under a clicked object, shared by vision's segmentation at a click and the detector
#: (one setting, so the mask and the object's height rest on the same plane). [choice] 4 planes
#: (table, floor beside it, a wall or a robot's base, a shelf); 200 iterations find a plane holding a
#: fifth of the points with probability 0.8 each, enough near a click where the table holds more;
#: 30 deg of tilt from base +z, for a steep or badly calibrated real view (vision's whole-frame fit's);
#: 6000 points (4 planes cost 4 RANSACs: 20,000 points took 25 ms each here, and a plane holding a
#: tenth of 6000 is still 600 points).
CLICK_PLANE_FIT = PlaneFitParams(max_points=6_000, ransac_iterations=200, tries=4, max_tilt_deg=30.0)
#: [choice] Only points within this of the click's 3-D point are searched: the largest graspable
#: object (``MAX_OBJECT_EXTENT_M`` below) and a rim of table around it.
CLICK_SUPPORT_RADIUS_M = 0.45
#: [choice] A graspable object is no larger than this in any direction: the 2F-85 closes on at most
#: 85 mm, and what a Kinova Gen3 (the dissertation's arm, sec. 8.4) lifts (2-4 kg) and a wheelchair
#: user fetches (YCB's largest: a pitcher 0.24 m, a cereal box 0.30 m) stays under 0.35 m. A larger
#: piece is table, furniture, a wall or the robot itself.
MAX_OBJECT_EXTENT_M = 0.35


def fit_support_under_click(points: np.ndarray, click_point: np.ndarray, *, distance_m: float,
                            T_base_cam: np.ndarray | None, seed: int = 0) -> SupportPlane | None:
    """The support plane under the clicked object, from (N, 3) ``points`` in the camera frame C and
    the click's 3-D point in C: :func:`fit_support_plane` near the point with :data:`CLICK_PLANE_FIT`,
    the gravity prior from ``T_base_cam`` when it is known (:func:`up_in_camera`)."""
    return fit_support_plane(points, distance_m=distance_m, up=up_in_camera(T_base_cam), near_point=click_point,
                             near_radius_m=CLICK_SUPPORT_RADIUS_M, params=CLICK_PLANE_FIT, seed=seed)

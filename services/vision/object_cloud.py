"""The object's own points in a fused scene cloud, when no segmentation mask is at hand (path a).

The support is the plane under the user's selected point (the core fit: RANSAC, facing base +z);
what stands on it is clustered by distance (DBSCAN), and the object is the cluster nearest the
selected point. Touching objects end up in one
cluster here: with a segmentation mask, the fusion's masked points are used instead.
"""
from __future__ import annotations

import numpy as np
import open3d as o3d
from scipy import ndimage

from services.core.support import UP_BASE, SupportPlane, fit_support_plane

#: Points within this distance of the support plane belong to it (m) [choice: about 3x the depth
#: noise of a D435 at 0.5 m, so the table's noise band is removed whole].
SUPPORT_DISTANCE_M = 0.004
#: Two object points closer than this are one object (m) [choice: 3 fusion voxels, 6 mm; gaps
#: between separate objects are wider than that in a tidy tabletop scene].
CLUSTER_EPS_M = 0.006
CLUSTER_MIN_POINTS = 10
#: The selected point must lie this close to the cluster it picks (m).
SELECT_RADIUS_M = 0.03


class ObjectCloudError(ValueError):
    """No object found near the selected point."""


def support_under(points_base: np.ndarray, point_base: np.ndarray) -> SupportPlane | None:
    """The support plane under the selected point, out of (N, 3) points in B round it (the core fit:
    RANSAC near the point, facing base +z); None when there is none."""
    return fit_support_plane(np.asarray(points_base, dtype=np.float64), distance_m=SUPPORT_DISTANCE_M, up=UP_BASE,
                             near_point=np.asarray(point_base, dtype=np.float64))


def object_points_near(points_base: np.ndarray, point_base: np.ndarray, support: SupportPlane | None = None
                       ) -> np.ndarray:
    """(M, 3) points of the object the selected point lies on, out of a scene cloud in B (z up).
    ``support``: the plane under the point when it is known (the fusion fits it on the first view
    while the arm moves on); else it is fitted here, to ``points_base``."""
    points = np.asarray(points_base, dtype=np.float64)
    if len(points) < CLUSTER_MIN_POINTS:
        raise ObjectCloudError(f"the scene cloud has {len(points)} points; nothing to cluster")
    # The fused cloud is already a crop round the point (the fusion's column, down to the support under the
    # tallest object): all of it is searched.
    if support is None:
        support = support_under(points, point_base)
    if support is None:
        raise ObjectCloudError("no support plane under the selected point")
    above = points[support.height_m(points) > SUPPORT_DISTANCE_M]
    if len(above) < CLUSTER_MIN_POINTS:
        raise ObjectCloudError("nothing stands on the support near the selected point (a flat object needs its mask)")
    reachable = reachable_from(above, point_base)
    if reachable.any():                # else nothing is near: the error below says how far the nearest is
        above = above[reachable]
    labels = np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(above)).cluster_dbscan(
        CLUSTER_EPS_M, CLUSTER_MIN_POINTS))
    kept = labels >= 0
    if not kept.any():
        raise ObjectCloudError("no cluster of points near the selected point")
    distance = np.linalg.norm(above[kept] - np.asarray(point_base), axis=1)
    nearest = int(np.argmin(distance))
    if distance[nearest] > SELECT_RADIUS_M:
        raise ObjectCloudError(f"the nearest object is {distance[nearest] * 100:.1f} cm from the selected point")
    return above[labels == labels[kept][nearest]]


def reachable_from(points: np.ndarray, point_base: np.ndarray) -> np.ndarray:
    """(N,) bool: the points that DBSCAN could put in a cluster within SELECT_RADIUS_M of the point.
    On a grid of CLUSTER_EPS_M cells, two points closer than that lie in the same or touching cells,
    so a DBSCAN cluster never leaves a connected group of occupied cells: the groups holding a point
    near the selected one are all the clustering needs (the other objects in the crop are left out,
    and the result is the same)."""
    cells = np.floor((points - points.min(axis=0)) / CLUSTER_EPS_M).astype(np.intp)
    occupied = np.zeros(cells.max(axis=0) + 1, bool)
    occupied[tuple(cells.T)] = True
    group = ndimage.label(occupied, structure=np.ones((3, 3, 3)))[0][tuple(cells.T)]
    near = np.sum((points - np.asarray(point_base)) ** 2, axis=1) <= SELECT_RADIUS_M ** 2
    return np.isin(group, np.unique(group[near]))

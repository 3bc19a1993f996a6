"""Object silhouette extraction (dissertation sec. 6.4.1) and its skeleton points.

The silhouette image shows the grasp plane of a pose: the x-y plane of its G, seen along the
approach. Image x (column) runs along G's x, image y (row) along G's y, and the pose's origin is
the centre pixel, so a quality-measure pose (x_px, y_px, theta) is a planar change of the pose
(theta from G's +x towards +y, about G's z). One pixel is SILHOUETTE_PIXEL_M: the pinhole model
at a depth of 0.5 m (sec. 6.4.1).

Two sources, as in the dissertation:
* the object cloud (Algorithm 6.1): the points in V_sroi (eq. 6.31) projected to a binary point
  image, each point's neighbours within r found with a KD-tree (SciPy), the convex hull of a point
  with more than 5 neighbours filled, a point with fewer left out (an outlier);
* a segmentation mask with its camera model (path b1 of Fig. 7.1): the mask is carried onto the
  grasp plane by the homography that plane induces between the plane image and the camera.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.spatial import cKDTree
from skimage.morphology import skeletonize

from services.core.gripper import GRIPPER, Box, Gripper2F85

from .geometry import to_frame
from .params import (
    FILL_MIN_NEIGHBOURS,
    FILL_RADIUS_M,
    POINT_CELL_PX,
    SILHOUETTE_PIXEL_M,
    SILHOUETTE_ROI_HEIGHT_M,
    SILHOUETTE_ROI_WIDTH_M,
)


@dataclass(frozen=True)
class CameraMask:
    """A segmentation mask and the camera it was seen by: pixel (row, col) = image (v, u)."""

    mask: np.ndarray
    """(H, W) bool or uint8, nonzero = object."""
    K: np.ndarray
    """(3, 3) pinhole intrinsics of the mask's image."""
    T_base_cam: np.ndarray
    """(4, 4) camera optical frame (z forward, x right, y down) in the base frame."""


@dataclass(frozen=True)
class Silhouette:
    """A binary image of the object in the grasp plane of ``T_base_plane``."""

    mask: np.ndarray
    """(H, W) bool, True = object."""
    T_base_plane: np.ndarray
    """The pose whose G x-y plane the image shows; its origin is the centre pixel."""
    pixel_m: float
    source: str
    """'cloud' (Algorithm 6.1) or 'mask' (a segmentation mask)."""

    @property
    def centre_px(self) -> np.ndarray:
        """(x, y) pixel of the plane pose's origin."""
        h, w = self.mask.shape
        return np.array([(w - 1) / 2, (h - 1) / 2])

    def to_px(self, xy_G_m: np.ndarray) -> np.ndarray:
        return self.centre_px + np.asarray(xy_G_m) / self.pixel_m

    def to_G(self, xy_px: np.ndarray) -> np.ndarray:
        return (np.asarray(xy_px) - self.centre_px) * self.pixel_m


def image_shape(pixel_m: float = SILHOUETTE_PIXEL_M) -> tuple[int, int]:
    """(H, W), odd, covering h_sroi x w_sroi around the centre pixel."""
    half_w = int(np.ceil(SILHOUETTE_ROI_WIDTH_M / 2 / pixel_m))
    half_h = int(np.ceil(SILHOUETTE_ROI_HEIGHT_M / 2 / pixel_m))
    return 2 * half_h + 1, 2 * half_w + 1


def silhouette_roi(gripper: Gripper2F85 = GRIPPER) -> Box:
    """V_sroi of eq. (6.31): from the palm to the fingertips, w_sroi x h_sroi across."""
    w, h = SILHOUETTE_ROI_WIDTH_M / 2, SILHOUETTE_ROI_HEIGHT_M / 2
    return Box((-w, -h, -gripper.palm_z_m), (w, h, gripper.fingertip_z_m))


def fill_point_image(points_px: np.ndarray, shape: tuple[int, int], radius_px: float) -> np.ndarray:
    """Algorithm 6.1: (H, W) uint8 0/1, the solid shape of the (N, 2) integer pixel points (x, y).

    Every point with more than FILL_MIN_NEIGHBOURS neighbours within ``radius_px`` gets the convex
    hull of itself and its neighbours filled; the others are outliers and are not drawn (unless a
    neighbour's hull covers them, so the result does not depend on the order of the points). The
    neighbour pairs come from one KD-tree query; the hulls are OpenCV's (C, no per-call Qhull setup:
    about 5 us a point, where SciPy's ConvexHull costs tens)."""
    out = np.zeros(shape, np.uint8)
    n = len(points_px)
    if n == 0:
        return out
    pairs = cKDTree(points_px).query_pairs(radius_px, output_type="ndarray")
    # Each point's neighbours and itself as rows of a sparse matrix (CSR: grouped in C).
    owner = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(n)])
    member = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(n)])
    rows = coo_matrix((np.ones(len(owner), np.int8), (owner, member)), shape=(n, n)).tocsr()
    members = points_px[rows.indices].astype(np.int32)
    start = rows.indptr.tolist()
    for i in np.flatnonzero(np.diff(rows.indptr) - 1 > FILL_MIN_NEIGHBOURS).tolist():
        cv2.fillConvexPoly(out, cv2.convexHull(members[start[i]:start[i + 1]]), 1)
    return out


def fill_small_holes(mask: np.ndarray, max_area_px: int) -> np.ndarray:
    """The mask with its holes (background regions not touching the image border, 4-connected) of
    at most ``max_area_px`` pixels filled."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats((~mask).astype(np.uint8), connectivity=4)
    x, y, w, h, area = stats.T
    height, width = mask.shape
    inner = (x > 0) & (y > 0) & (x + w < width) & (y + h < height)
    fill = inner & (area <= max_area_px)
    fill[0] = False  # label 0: the object itself
    return mask | fill[labels]


def from_cloud(T_base_plane: np.ndarray, object_points_base: np.ndarray,
               gripper: Gripper2F85 = GRIPPER, pixel_m: float = SILHOUETTE_PIXEL_M) -> Silhouette | None:
    """Sec. 6.4.1 from the object cloud; None when no point lies in V_sroi."""
    P = to_frame(T_base_plane, object_points_base)
    P = P[silhouette_roi(gripper).contains(P)]
    if len(P) == 0:
        return None
    shape = image_shape(pixel_m)
    h, w = shape
    # The pinhole model at depth 0.5 m: u = c_x + f x / 0.5, with f / 0.5 = 1 / pixel_m.
    px = np.rint(P[:, :2] / pixel_m + ((w - 1) / 2, (h - 1) / 2)).astype(np.int64)
    px = px[(px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0) & (px[:, 1] < h)]
    cell = (px[:, 1] // POINT_CELL_PX) * w + px[:, 0] // POINT_CELL_PX
    px = px[np.unique(cell, return_index=True)[1]]  # the point image's points, one per cell
    radius_px = FILL_RADIUS_M / pixel_m
    mask = fill_point_image(px, shape, radius_px).astype(bool)
    # [choice] Neighbouring hulls can leave pinholes where their rasterized edges do not meet; a
    # hole smaller than the fill disk cannot be an opening at this scale (a hull would have spanned
    # it) and would put a loop into the skeleton.
    mask = fill_small_holes(mask, max_area_px=int(np.pi * radius_px**2))
    if not mask.any():
        return None
    return Silhouette(mask, np.array(T_base_plane, dtype=np.float64), pixel_m, "cloud")


def from_mask(T_base_plane: np.ndarray, camera_mask: CameraMask, plane_z_m: float,
              pixel_m: float = SILHOUETTE_PIXEL_M) -> Silhouette | None:
    """The mask carried onto the plane z = plane_z_m of the pose's G; None if nothing of it lands
    in the image. Pixel (u, v) of the plane image is the point ((u - c_x) s, (v - c_y) s, z) of G;
    the homography K [R t] maps it to the camera pixel it is seen at."""
    h, w = image_shape(pixel_m)
    plane_to_G = np.array([
        [pixel_m, 0.0, -(w - 1) / 2 * pixel_m],
        [0.0, pixel_m, -(h - 1) / 2 * pixel_m],
        [0.0, 0.0, plane_z_m],
        [0.0, 0.0, 1.0],
    ])
    T_cam_plane = np.linalg.solve(camera_mask.T_base_cam, T_base_plane)
    H = camera_mask.K @ (T_cam_plane[:3, :] @ plane_to_G)
    src = (np.asarray(camera_mask.mask) != 0).astype(np.uint8)
    warped = cv2.warpPerspective(src, H, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    # Plane points behind the camera would map through the homography too: drop them.
    corners = plane_to_G @ np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], float).T
    if np.any((T_cam_plane[2, :] @ corners) <= 0):
        return None
    mask = warped.astype(bool)
    if not mask.any():
        return None
    return Silhouette(mask, np.array(T_base_plane, dtype=np.float64), pixel_m, "mask")


def skeleton_points(silhouette: Silhouette) -> np.ndarray:
    """(K, 2) float (x, y) pixels of the silhouette's skeleton (scikit-image), sec. 6.4.1."""
    rows, cols = np.nonzero(silhouette.mask)
    r0, c0 = max(rows.min() - 1, 0), max(cols.min() - 1, 0)  # skeletonize only the object's box
    crop = silhouette.mask[r0:rows.max() + 2, c0:cols.max() + 2]
    rows, cols = np.nonzero(skeletonize(crop))
    return np.column_stack([cols + c0, rows + r0]).astype(np.float64)

"""Two-view fusion of hand-camera clouds in the base frame B, for unknown objects (dissertation sec. 4.3).

"The 3D geometry information is retrieved for unknown objects by combining the point clouds from
the robot hand camera in different view directions ... the camera's pose in the robot base frame
should also be calculated so that the received point cloud can be transformed into the robot base
frame for point cloud combination" (sec. 4.3, Fig. 4.9). Per view (usually the two predefined view
poses of sec. 8.3.1):

  1. deproject the depth image and move it into B with the frame's ``T_base_cam``;
  2. keep the points in a vertical column round the selected point (in B, z up): within
     ``crop_radius_m`` of it horizontally, from ``crop_below_m`` under it to ``crop_radius_m`` over it;
  3. voxel-downsample (``voxel_m``), drop statistical outliers (the flying pixels at depth
     edges), estimate normals turned towards that view's camera (open3d).

The first view is the reference (:class:`ReferenceView`): step 3 in full, its KD-tree, and the
support plane under the selected point; the workflow prepares it while the arm moves on to the
second view pose. Every further view, after steps 1-2 and the voxel grid:

  4. when ``align`` is on, is registered to the first by point-to-plane ICP (coarse to fine,
     ``align_distances_m``), only along the directions the surfaces pin down
     (:func:`_icp_observable`): "the accuracy ... mainly depends on the accuracy of the camera
     sensors and the camera-robot calibration" (sec. 4.3), and ICP takes out the few mm a
     calibration or the arm's kinematics leave. The residual is measured before and after, as the
     median point-to-plane distance of a view's points to the first view's surface where they
     overlap. A correction larger than ``max_correction_m`` / ``max_correction_deg``, or one that
     does not lower the residual by ``align_min_gain_m``, is refused (ICP slid along the table or
     round a cylinder) and the camera poses are kept;
  5. adds what the first view has not seen: its points on a surface the first view holds
     (``same_surface_m``, facing both cameras) are left out, and only the rest goes through the rest
     of step 3. The first view's points stand for the shared surface, so a pose error ICP did not
     take out leaves no doubled surface, and step 3's outlier and normal searches, the costliest part
     after the scan, run on the 15-40 % of the second view that is new.

The result is the scene cloud in B (object and its surroundings: what the grasp detector and the
refinement's collision checks need) and, when per-view object masks are given, the object's own
points. Bad input raises :class:`FusionError`. The names in ``quotes`` above are the fields of
:class:`FusionParams`, ``[fusion]`` in the vision service's settings.
"""
from __future__ import annotations

import math
import threading
from collections import OrderedDict
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from services.core.frames import RGBD
from services.core.support import MAX_OBJECT_EXTENT_M, SupportPlane
from services.vision.object_cloud import support_under


@dataclass(frozen=True)
class FusionParams:
    """The fusion's parameters; ``[fusion]`` in the vision service's settings."""

    crop_radius_m: float = 0.15
    """[choice] Radius of the crop around the selected point. Sec. 4.3 keeps "the point cloud around the
    user-selected point and within the gripper's grasp region"; which region is the detector's to say,
    so the fused scene must hold every surface the gripper can meet: the pre-grasp distance of sec. 7.2
    (0.1 m) plus half the 2F-85 stroke (0.0425 m), rounded up. Objects up to 30 cm across fit. It is the
    radius of a vertical column (see ``crop_below_m``), and how far the crop reaches above the point."""
    crop_below_m: float = MAX_OBJECT_EXTENT_M + 0.02
    """[choice] How far under the selected point the column reaches. The user clicks an object where
    a view from above sees it, on its top, and the support under it must be in the fused cloud (the
    object is cut from it, the refinement's clearance is measured from it): a ball of ``crop_radius_m``
    lost the table under objects taller than 15 cm (issue 13's sec. 8.3 run: a cracker box and a chips
    can, 21-24 cm, and a bottle). The tallest graspable object (``MAX_OBJECT_EXTENT_M``,
    services/core/support.py), plus 2 cm for the table's noise band and a click a little below the top."""
    voxel_m: float = 0.002
    """[choice] Voxel of the fused cloud: the point spacing the refinement's bins assume (2 to 3 mm,
    services/refine/refinement/params.py), about the D435's depth noise at 0.5 m."""
    outlier_neighbours: int = 20
    """Statistical outlier removal: a point whose mean distance to its 20 neighbours is more than ..."""
    outlier_std_ratio: float = 2.0
    """... 2 standard deviations above the average is dropped (open3d's documented example values)."""
    normal_radius_voxels: float = 4.0
    """[choice] Normal estimation radius in voxels: each normal fits a plane to about 10 to 30 points ..."""
    normal_max_neighbours: int = 30
    """... and to at most this many (open3d's documented example value)."""
    align_distances_m: tuple[float, ...] = (0.02, 0.008, 0.004)
    """[choice] Correspondence distances of the coarse-to-fine ICP between views, widest first: the first
    takes in a camera pose off by up to 2 cm (a 1 deg calibration error moves a point 0.5 m away by
    9 mm), the last only the depth noise (about 3 sigma at 0.5 m). Each stage runs on the clouds thinned
    to half its distance (10, 4, 2 mm voxels): the wide stages need no fine points, and cost 8 times less."""
    align_min_gain_m: float = 0.001
    """[choice] A correction is applied only when it lowers the residual by at least 1 mm. Below that the
    views already agree to the depth noise, and ICP only slides along the directions the scene does not
    pin down: measured on a mug on the table (a cylinder on a plane), 26 mm of slide at no gain."""
    icp_iterations: int = 30
    """Iteration cap per stage (open3d's default)."""
    icp_converged_m: float = 1e-4
    """A stage stops when its step moves the points by less than 0.1 mm, a tenth of the depth noise."""
    degenerate_eigen_ratio: float = 0.01
    """[choice] An ICP direction whose eigenvalue is under 1 % of the largest is left alone: the
    surfaces hardly pin it down, so an update there fits the noise, not the views. A plane leaves
    three directions at 0; measured on a mug on the table (tests/vision/test_fusion.py), the turn about
    the mug's axis had 0.002 to 0.003 of the largest, the next direction 0.045 or more."""
    max_correction_m: float = 0.03
    """[choice] Largest view correction accepted, its shift ..."""
    max_correction_deg: float = 5.0
    """... and its turn: beyond what a calibrated arm is off by, a larger one means ICP slid along a
    plane or onto another object."""
    icp_max_points: int = 4000
    """[choice] ICP and the residuals use at most this many of the moving view's points (an even
    stride through them; the fixed view keeps all of its own): six unknowns are pinned down by far
    fewer, and the nearest-neighbour queries of every step cost in proportion. Measured on the mug
    scene of tests/vision/test_fusion.py: the same correction to 0.1 mm, a third of the time."""
    same_surface_m: float = 0.003
    """[choice] A later view's point lies on a surface the first view holds (and adds nothing: step 5)
    when a first-view point is within this across and the point within this of its tangent plane:
    1.5 voxels, the farthest a point of one 2 mm sampling of a surface lies from the nearest point of
    another, plus the depth noise (about 1 mm at 0.5 m). As thick as a cup's wall (3 mm): its other
    side is told apart by facing away from the first view."""
    min_view_points: int = 100
    """A view with fewer points than this in the crop is refused: it holds no surface worth fusing
    (also the fewest ICP correspondences a step is solved from)."""

    def __post_init__(self) -> None:
        for name in ("crop_radius_m", "crop_below_m", "voxel_m", "outlier_std_ratio", "normal_radius_voxels", "align_min_gain_m",
                     "icp_converged_m", "max_correction_m", "max_correction_deg", "same_surface_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        if not self.voxel_m < self.crop_radius_m:
            raise ValueError(f"voxel_m must be smaller than crop_radius_m ({self.crop_radius_m} m), got {self.voxel_m!r}")
        for name, least in (("outlier_neighbours", 1), ("normal_max_neighbours", 3), ("icp_iterations", 1),
                            ("min_view_points", 6), ("icp_max_points", 6)):   # a normal fits a plane to 3 points; ICP solves 6 unknowns
            if not getattr(self, name) >= least:
                raise ValueError(f"{name} must be >= {least}, got {getattr(self, name)!r}")
        distances = self.align_distances_m
        if not (distances and all(math.isfinite(d) and d > 0 for d in distances)
                and all(a >= b for a, b in zip(distances, distances[1:]))):
            raise ValueError(f"align_distances_m must be distances > 0, widest first, got {distances!r}")
        if not 0 <= self.degenerate_eigen_ratio < 1:
            raise ValueError(f"degenerate_eigen_ratio must be in [0, 1), got {self.degenerate_eigen_ratio!r}")
        if not self.max_correction_deg <= 180:
            raise ValueError(f"max_correction_deg must be at most 180, got {self.max_correction_deg!r}")


DEFAULT_FUSION = FusionParams()


class ReferenceView:
    """The first view, processed in full (step 3), and what aligning the others to it needs: its
    KD-tree, its copies thinned for the coarse ICP stages, and the support plane under the selected
    point. Built once (the workflow prepares it while the arm moves on to the next view pose, and
    a :class:`ViewCache` keeps it) and only read after."""

    def __init__(self, cloud: o3d.geometry.PointCloud, center: np.ndarray, params: FusionParams):
        self.cloud, self.center = cloud, center
        self.points, self.normals = np.asarray(cloud.points), np.asarray(cloud.normals)
        self.tree = cKDTree(self.points)
        self.stages = []        # per ICP stage: (points, normals, KD-tree) thinned to half its distance
        for distance in params.align_distances_m:
            thinned = _thinned(cloud, distance / 2, params)
            points = np.asarray(thinned.points)
            self.stages.append((points, np.asarray(thinned.normals), self.tree if thinned is cloud else cKDTree(points)))
        self._support: list[SupportPlane | None] = []
        self._lock = threading.Lock()

    @property
    def support(self) -> SupportPlane | None:
        """The support plane under the selected point, fitted to this view's crop
        (:func:`services.vision.object_cloud.support_under`); fitted on first use. The other views
        are aligned to this one, so the plane stands in the fused cloud as it does here."""
        with self._lock:
            if not self._support:
                self._support.append(support_under(self.points, self.center))
            return self._support[0]


class ViewCache:
    """The last few views' processed crops, keyed by the frame's id, the crop centre, the view's
    role (the first view, the reference, is processed in full: :class:`ReferenceView`; the others
    are voxelized crops, until they are aligned to it) and the parameters: a view prepared while the
    arm moves on (``vision/scene`` with view 0 alone) is not processed again when both views are
    fused. A frame id names one frame's pixels and camera pose (``services/core/frames.py``), so no
    hashing. References are shared (read-only); the other crops are copied in and out."""

    def __init__(self, size: int = 4):
        self.size = size
        self._entries: OrderedDict[tuple, ReferenceView | o3d.geometry.PointCloud] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0

    @staticmethod
    def key(frame: RGBD, center: np.ndarray, index: int, params: FusionParams) -> tuple:
        return frame.frame_id, tuple(np.round(center, 6)), index == 0, params

    def reference(self, frame: RGBD, center: np.ndarray, params: FusionParams = DEFAULT_FUSION) -> ReferenceView:
        """The first view, its support plane fitted (the prepare step has the time for it)."""
        view = self._get(frame, center, 0, params, lambda: _reference(frame, center, params))
        view.support
        return view

    def crop(self, frame: RGBD, center: np.ndarray, index: int, params: FusionParams = DEFAULT_FUSION
             ) -> o3d.geometry.PointCloud:
        """Another view's voxelized crop (a copy)."""
        return o3d.geometry.PointCloud(self._get(frame, center, index, params, lambda: _crop(frame, center, index, params)))

    def _get(self, frame: RGBD, center: np.ndarray, index: int, params: FusionParams, make):
        key = self.key(frame, center, index, params)
        with self._lock:
            cached = self._entries.get(key)
            if cached is not None:
                self._entries.move_to_end(key)
                self.hits += 1
                return cached
        view = make()
        with self._lock:
            self._entries[key] = view
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)
        return view


class FusionError(ValueError):
    """Bad input to the fusion: no frames, a frame without camera pose, an empty crop, bad masks."""


@dataclass(frozen=True)
class ViewAlignment:
    """How one view was registered to the first (identity and zeros for the first itself)."""

    correction: np.ndarray      # (4, 4) T applied in B: T_base_cam_corrected = correction @ T_base_cam
    applied: bool               # False when refused (or align off); correction is then the identity
    residual_before_m: float    # median point-to-plane distance to the first view where they overlap
    residual_after_m: float
    overlap: float              # fraction of the view's points within align_distances_m[0] of the first view
    added: float = 1.0          # fraction of the view's points that the first view had not seen (step 5)


@dataclass(frozen=True)
class FusedCloud:
    """The fused cloud in the base frame B."""

    points_base: np.ndarray                 # (N, 3)
    normals_base: np.ndarray                # (N, 3), unit, towards the camera that saw each point
    colors_rgb: np.ndarray                  # (N, 3) uint8
    object_points_base: np.ndarray | None   # (M, 3) points inside the object masks, when given
    T_base_cam: list[np.ndarray]            # per view, after the correction
    alignments: list[ViewAlignment]         # per view
    reference: ReferenceView                # the first view; its ``support`` is the plane under the point

    @property
    def residual_m(self) -> float:
        """The largest remaining residual between a view and the first."""
        return max((a.residual_after_m for a in self.alignments[1:]), default=0.0)


def fuse_views(frames: Sequence[RGBD], center_base: Sequence[float], *,
               masks: Sequence[np.ndarray | None] | None = None, align: bool = True, cache: ViewCache | None = None,
               params: FusionParams = DEFAULT_FUSION) -> FusedCloud:
    """Fuse the views' clouds around ``center_base`` (the selected point in B, metres).

    ``masks``: per frame an (H, W) object mask or None; the object's points are returned apart too.
    ``cache``: processed views to reuse and keep (the result is the same with or without).
    """
    frames = list(frames)
    if not frames:
        raise FusionError("fusion needs at least one frame")
    center = np.asarray(center_base, dtype=np.float64)
    if center.shape != (3,) or not np.isfinite(center).all():
        raise FusionError(f"center_base must be 3 finite numbers (metres in B), got {center_base!r}")
    if masks is None:
        masks = [None] * len(frames)
    masks = list(masks)
    if len(masks) != len(frames):
        raise FusionError(f"{len(masks)} masks for {len(frames)} frames")
    for i, (frame, mask) in enumerate(zip(frames, masks)):
        if frame.T_base_cam is None:
            raise FusionError(f"frame {i} has no camera pose (T_base_cam): its points cannot be placed in B")
        if mask is not None and np.shape(mask) != frame.shape:
            raise FusionError(f"mask {i} is {np.shape(mask)}, its frame {frame.shape}")

    reference = cache.reference(frames[0], center, params) if cache is not None else _reference(frames[0], center, params)
    views = [reference.cloud]
    T_base_cam = [np.asarray(frames[0].T_base_cam, dtype=np.float64)]
    alignments = [ViewAlignment(np.eye(4), False, 0.0, 0.0, 1.0)]
    for i, frame in enumerate(frames[1:], start=1):
        crop = cache.crop(frame, center, i, params) if cache is not None else _crop(frame, center, i, params)
        alignment = _align(crop, reference, center, params) if align else _unaligned(crop, reference, params)
        crop.transform(alignment.correction)
        T_base_cam.append(alignment.correction @ frame.T_base_cam)
        added = np.flatnonzero(~on_reference_surface(reference, np.asarray(crop.points), T_base_cam[-1][:3, 3], params))
        views.append(_cleaned(crop.select_by_index(added), T_base_cam[-1][:3, 3], params))
        alignments.append(replace(alignment, added=len(added) / len(crop.points)))

    object_points = None
    if any(m is not None for m in masks):
        object_points = np.vstack([_object_points(frame, T, mask, view)
                                   for frame, T, mask, view in zip(frames, T_base_cam, masks, views) if mask is not None])
    # What a view adds lies off the first view's surfaces (step 5), each on its own voxel grid: the
    # union of two views needs no second grid (one would merge a sixth of the points, 2 mm apart).
    # Later views are tested against the first only, so from three views on, two of them may add
    # the same surface: the grid merges it.
    merged = o3d.geometry.PointCloud()
    for view in views:
        merged += view
    if len(views) > 2:
        merged = merged.voxel_down_sample(params.voxel_m)
    merged.normalize_normals()
    return FusedCloud(points_base=np.asarray(merged.points), normals_base=np.asarray(merged.normals),
                      colors_rgb=np.round(np.asarray(merged.colors) * 255).astype(np.uint8),
                      object_points_base=object_points, T_base_cam=T_base_cam, alignments=alignments, reference=reference)


def in_crop(points_base: np.ndarray, center_base: np.ndarray, params: FusionParams = DEFAULT_FUSION) -> np.ndarray:
    """(N,) bool: the (N, 3) points in B inside the crop column round ``center_base`` (step 2 above)."""
    d = np.asarray(points_base, dtype=np.float64) - center_base
    r = params.crop_radius_m
    return (d[:, 0] ** 2 + d[:, 1] ** 2 <= r * r) & (d[:, 2] >= -params.crop_below_m) & (d[:, 2] <= r)


def crop_window(frame: RGBD, center_base: np.ndarray, params: FusionParams = DEFAULT_FUSION) -> np.ndarray:
    """(H, W) bool: the pixels whose rays can meet the crop column round ``center_base`` (the image
    of its bounding box), so that only they are deprojected (the column of a 10 cm tall object seen
    from 0.45 m covers about a quarter of a D435 image); every pixel when the box reaches behind the camera."""
    h, w = frame.shape
    r = params.crop_radius_m
    corners = np.array([(x, y, z) for x in (-r, r) for y in (-r, r) for z in (-params.crop_below_m, r)])
    T_cam_base = np.linalg.inv(frame.T_base_cam)
    p = (np.asarray(center_base) + corners) @ T_cam_base[:3, :3].T + T_cam_base[:3, 3]
    window = np.zeros((h, w), bool)
    if (p[:, 2] <= 1e-3).any():
        window[:] = True
        return window
    # A box in front of the camera images into the convex hull of its corners' images.
    k = frame.intrinsics
    u, v = k.cx_px + k.fx_px * p[:, 0] / p[:, 2], k.cy_px + k.fy_px * p[:, 1] / p[:, 2]
    u0, u1 = (int(np.clip(b, 0, w)) for b in (np.floor(u.min()), np.ceil(u.max()) + 1))
    v0, v1 = (int(np.clip(b, 0, h)) for b in (np.floor(v.min()), np.ceil(v.max()) + 1))
    window[v0:v1, u0:u1] = True
    return window


def _crop(frame: RGBD, center: np.ndarray, index: int, params: FusionParams) -> o3d.geometry.PointCloud:
    """One view's crop in B (steps 1 and 2), voxelized, with colours."""
    valid = (frame.depth_m > 0) & crop_window(frame, center, params)
    points = frame.points_base(valid)
    keep = in_crop(points, center, params)
    if keep.sum() < params.min_view_points:
        raise FusionError(f"frame {index}: {int(keep.sum())} depth points within {params.crop_radius_m} m of the "
                          f"selected point {np.round(center, 3).tolist()} (down to {params.crop_below_m} m under it; "
                          f"at least {params.min_view_points}); does the camera see it?")
    kept = np.zeros(frame.shape, bool)
    kept[valid] = keep                 # the kept pixels, in the row-major order of the points
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points[keep]))
    pc.colors = o3d.utility.Vector3dVector(frame.color_rgb[kept] / 255.0)
    return pc.voxel_down_sample(params.voxel_m)


def _cleaned(pc: o3d.geometry.PointCloud, camera_base: np.ndarray, params: FusionParams) -> o3d.geometry.PointCloud:
    """Step 3's rest: statistical outliers dropped, normals estimated and turned towards the camera."""
    if len(pc.points) <= params.outlier_neighbours:
        # Too few points to tell a surface from outliers (what a second view adds where it sees
        # nothing new): nothing is added, and the fused cloud keeps a normal for every point.
        return o3d.geometry.PointCloud()
    pc, _ = pc.remove_statistical_outlier(params.outlier_neighbours, params.outlier_std_ratio)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(params.normal_radius_voxels * params.voxel_m,
                                                             params.normal_max_neighbours))
    pc.orient_normals_towards_camera_location(camera_base)
    return pc


def _reference(frame: RGBD, center: np.ndarray, params: FusionParams) -> ReferenceView:
    return ReferenceView(_cleaned(_crop(frame, center, 0, params), frame.T_base_cam[:3, 3], params), center, params)


def on_reference_surface(reference: ReferenceView, points: np.ndarray, camera_base: np.ndarray, params: FusionParams) -> np.ndarray:
    """(N,) bool: the (aligned) points of another view that lie on a surface the reference already
    holds: a reference point within ``same_surface_m`` across, the point within ``same_surface_m``
    of its tangent plane, and that surface facing this view's camera too (the other side of a
    cup's 4 mm wall faces away, and is new)."""
    distance, nearest = reference.tree.query(points, distance_upper_bound=params.same_surface_m)
    near = np.flatnonzero(np.isfinite(distance))
    q, n = reference.points[nearest[near]], reference.normals[nearest[near]]
    on_plane = np.abs(np.einsum("ij,ij->i", points[near] - q, n)) <= params.same_surface_m
    facing = np.einsum("ij,ij->i", camera_base - points[near], n) > 0
    seen = np.zeros(len(points), bool)
    seen[near[on_plane & facing]] = True
    return seen


def _object_points(frame: RGBD, T_base_cam: np.ndarray, mask: np.ndarray, view: o3d.geometry.PointCloud) -> np.ndarray:
    """The points of the view's processed crop (voxelized, outliers dropped; for a view after the
    first, what it added) that its camera, at ``T_base_cam``, sees in ``mask``: the object's
    points, cleaned once with the scene's."""
    points = np.asarray(view.points)
    T_cam_base = np.linalg.inv(T_base_cam)
    p = points @ T_cam_base[:3, :3].T + T_cam_base[:3, 3]
    k = frame.intrinsics
    h, w = frame.shape
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(k.cx_px + k.fx_px * p[:, 0] / p[:, 2])
        v = np.round(k.cy_px + k.fy_px * p[:, 1] / p[:, 2])
    seen = (p[:, 2] > 0) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    inside = np.zeros(len(points), bool)
    inside[seen] = np.asarray(mask).astype(bool)[v[seen].astype(int), u[seen].astype(int)]
    return points[inside].copy()


def _align(view: o3d.geometry.PointCloud, reference: ReferenceView, center: np.ndarray,
           params: FusionParams) -> ViewAlignment:
    """Degeneracy-aware point-to-plane ICP of ``view`` onto the reference, coarse to fine; refused
    when implausible or of no gain (see the module docstring)."""
    before, overlap_before = residual(view, reference, np.eye(4), params)
    if before < params.align_min_gain_m:
        # No correction can lower a residual by more than the residual itself: the views agree,
        # and ICP (a third of the fusion after the scan) is not run.
        return ViewAlignment(np.eye(4), False, before, before, overlap_before)
    T = np.eye(4)
    for distance, (points, normals, tree) in zip(params.align_distances_m, reference.stages):
        source = np.asarray(_thinned(view, distance / 2, params).points)
        T = _icp_observable(_at_most(source, params.icp_max_points), points, normals, tree, T, distance, center, params)
    after, overlap = residual(view, reference, T, params)
    angle_deg = np.degrees(Rotation.from_matrix(T[:3, :3]).magnitude())
    plausible = np.linalg.norm(T[:3, 3]) <= params.max_correction_m and angle_deg <= params.max_correction_deg
    if not plausible or after > before - params.align_min_gain_m:
        return ViewAlignment(np.eye(4), False, before, before, overlap_before)
    return ViewAlignment(T, True, before, after, overlap)


def _icp_observable(source: np.ndarray, target: np.ndarray, normals: np.ndarray, tree: cKDTree, T: np.ndarray,
                    distance: float, center: np.ndarray, params: FusionParams) -> np.ndarray:
    """Point-to-plane ICP (Gauss-Newton, small-angle steps) that moves only along the directions
    the surfaces pin down (``tree``: the KD-tree of ``target``).

    open3d's ICP solves every direction, and where the scene is symmetric (a cylinder on a plane)
    the solution slides freely: measured 27 deg round a mug's axis with the residual unchanged.
    Here each step solves the 6 x 6 normal equations in their eigenbasis and leaves out directions
    whose eigenvalue is below ``degenerate_eigen_ratio`` of the largest (Zhang et al., "On degeneracy
    of optimization-based state estimation problems", ICRA 2016): there the camera pose, the prior,
    stands. Rotations are taken about the crop centre and scaled by the crop radius, so a unit of
    rotation moves the points as far as a unit of translation and the eigenvalues compare."""
    radius = params.crop_radius_m
    for _ in range(params.icp_iterations):
        moved = source @ T[:3, :3].T + T[:3, 3]
        d, index = tree.query(moved, distance_upper_bound=distance)
        near = np.isfinite(d)
        if near.sum() < params.min_view_points:
            break
        p, q, n = moved[near], target[index[near]], normals[index[near]]
        J = np.hstack([np.cross(p - center, n) / radius, n])       # d(residual) / d(rotation * radius, translation)
        r = np.einsum("ij,ij->i", p - q, n)
        eigenvalues, V = np.linalg.eigh(J.T @ J)
        keep = eigenvalues > params.degenerate_eigen_ratio * eigenvalues[-1]
        x = -V[:, keep] @ ((V[:, keep].T @ (J.T @ r)) / eigenvalues[keep])
        step = np.eye(4)
        step[:3, :3] = Rotation.from_rotvec(x[:3] / radius).as_matrix()
        step[:3, 3] = center + x[3:] - step[:3, :3] @ center          # the rotation is about the crop centre
        T = step @ T
        if np.linalg.norm(x) < params.icp_converged_m:
            break
    return T


def _at_most(points: np.ndarray, n: int) -> np.ndarray:
    """Every k-th point, so that at most ``n`` remain (all when there are no more)."""
    return points[::-(-len(points) // n)] if len(points) > n else points


def _thinned(pc: o3d.geometry.PointCloud, voxel_m: float, params: FusionParams) -> o3d.geometry.PointCloud:
    """``pc`` on a coarser voxel grid; itself when that is no coarser than the fusion's own voxel."""
    if voxel_m <= params.voxel_m:
        return pc
    out = pc.voxel_down_sample(voxel_m)
    if out.has_normals():
        out.normalize_normals()
    return out


def _unaligned(view: o3d.geometry.PointCloud, reference: ReferenceView, params: FusionParams) -> ViewAlignment:
    before, overlap = residual(view, reference, np.eye(4), params)
    return ViewAlignment(np.eye(4), False, before, before, overlap)


def residual(view: o3d.geometry.PointCloud, reference: ReferenceView, T: np.ndarray,
             params: FusionParams = DEFAULT_FUSION) -> tuple[float, float]:
    """(median point-to-plane distance, overlap fraction) of ``view`` moved by T against the
    reference's surface, over the view's points (``icp_max_points`` of them) within the first
    (widest) ICP distance of it. Point-to-plane, because the distance between two samplings of one
    surface is not zero point to point."""
    points = _at_most(np.asarray(view.points), params.icp_max_points) @ T[:3, :3].T + T[:3, 3]
    distance, nearest = reference.tree.query(points, distance_upper_bound=params.align_distances_m[0])
    near = np.isfinite(distance)
    if not near.any():
        return float("inf"), 0.0
    offset = points[near] - reference.points[nearest[near]]
    to_plane = np.abs(np.einsum("ij,ij->i", offset, reference.normals[nearest[near]]))
    return float(np.median(to_plane)), float(near.mean())

"""Model-free initial grasps: antipodal sampling near the selected point (dissertation sec. 5.1).

The dissertation runs Contact-GraspNet on the depth image with a small square mask at the selected
pixel, so that it returns grasps only around that point (Fig. 5.2). Without downloadable weights
this detector keeps the same input, mask and output, and replaces the network by geometry:

1. Support plane. RANSAC (open3d) on the frame's cloud near the click, the plane right under the
   clicked object (``services.core.support.fit_support_under_click``, the fit vision's segmentation
   makes at the same click); heights are measured from it and the gripper is kept
   ``table_clearance_m`` above it analytically.
2. Completion. A single view sees only the camera side of an object; the hidden contact faces a
   parallel-jaw grasp needs are inferred with the tabletop assumption that everything above the
   support is solid down to it: a height map (max height per cell) whose columns become surface
   points (tops and walls). Walls are only made where the top's continuation would have been in
   view, so an object cut off by the image border gets no invented far side. Connected columns
   are the objects; the one under the mask is the selected object, the others are neighbours.
3. No grasp for thin objects. If the selected object is lower than ``min_object_height_m`` (2 cm,
   sec. 8.3.2 group 1: "indistinguishable from the background table"), or nothing stands above
   the support at the mask, the answer is [] and the orchestrator takes the silhouette path.
4. Antipodal sampling. Seed points on the object surface near the selected pixel's ray; for
   each, two partners among the antipodal ones (the contact line inside both friction cones,
   open3d normals; the pair within the stroke; its image segment crossing the square mask): the
   most antipodal and the nearest (the classic sampler's first exit: a cup's wall). The mask keeps
   grasps "only around the user-selected point" (5.1) as grasps whose fingers close across it,
   since the contacts themselves are often on the hidden side. Each pair gives ``approaches``
   poses turned about the contact line, the contacts at the contact-centre depth d_c of G
   (sec. 6.1, eq. 6.7).
5. Fingers close where they would: the object's extent inside the closing region V_gr (eq. 6.8)
   gives the real contacts and width; the pose is centred between them (the 2F-85's fingers close
   symmetrically, an off-centre pose would push the object).
6. Collision check with the 2F-85 boxes of ``services.core.collision`` (fingers at the opening,
   housing, forearm, each swept back along the approach by ``approach_sweep_m``): no box below the
   support + clearance, no scene point inside a box, no neighbour point between the fingers.

The score in [0, 1] is the product of three factors:
  * antipodality: how far inside the friction cone (mu = ``friction_coefficient``) the contact
    normals are, for the worse finger (1 = normals along the closing axis, 0 = on the cone edge);
  * contact area: the smaller finger's contact patch (surface within ``contact_band_m`` of the pad)
    as a fraction of the pad area (finger width x finger length): deeper, flatter contacts;
  * balance: exp(-arm / (finger_width / 2)), arm = the lever of gravity about the closing axis
    from the object's centre of mass (the height map's column centroid) - the torque only pad
    friction resists, the rotation in the hand that the ch. 3 measure penalizes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import ClassVar

import numpy as np
import open3d as o3d
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy import ndimage
from scipy.spatial import cKDTree

from services.core.arm import PREGRASP_DISTANCE_M
from services.core.collision import GripperBoxes, any_point_in_boxes, gripper_boxes, lowest_point_m
from services.core.gripper import GRIPPER, Gripper2F85
from services.core.support import SupportPlane, fit_support_under_click
from services.detect.detector import GraspCandidate, GraspDetector, check_request, mask_side_px, square_mask
from services.core.frames import RGBD

# --- constants that are not worth a config field ----------------------------------------------------
MIN_COMPONENT_CELLS = 4
"""[choice] connected height-map regions smaller than this (36 mm^2 at 3 mm cells) are sensor
speckle, not objects."""
MIN_OBJECT_MASK_FRACTION = 0.1
"""[choice] at least this fraction of the mask's points must lie on an object's footprint for the
click to be on an object (the mask around a click near an edge covers some table)."""
NORMAL_RADIUS_CELLS = 3.0
"""[choice] normals from neighbours within 3 cells (9 mm): wide enough to average depth noise and
the height map's steps, small against the 22 mm pad."""
NORMAL_MAX_NN = 30
"""[choice] at most this many neighbours per normal (open3d hybrid search)."""
BORDER_MARGIN_PX = 2
"""[choice] a wall is made only if the top's continuation projects this far inside the image."""


class NoGraspReason(StrEnum):
    """Why a detection returned no grasp (a result, not an error)."""

    NONE = ""
    NO_SUPPORT = "no_support_plane"          # no table-like plane near the click
    NOTHING_SELECTED = "nothing_selected"    # the mask lies on the support (or on something within its band)
    THIN_OBJECT = "thin_object"              # below min_object_height_m (sec. 8.3.2, group 1)
    NO_GRASP_FOUND = "no_grasp_found"        # no collision-free antipodal grasp in the mask


class AntipodalConfig(BaseModel):
    """Settings of the antipodal detector; each says where its default comes from."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, use_attribute_docstrings=True)

    mask_side_m: float = Field(GRIPPER.stroke_m / 2, gt=0.0, le=0.5)
    """Side of the small square mask of sec. 5.1 on the surface at the click (converted to pixels at
    its depth: 75 px at 0.35 m with a D435). The dissertation gives no number; [choice] half the
    2F-85 stroke (42.5 mm): a slightly off click on a small object still has its grasps, grasps
    far along a long object stay out."""
    cell_m: float = Field(0.003, gt=0.0, le=0.02)
    """[choice] height-map cell and contact-cloud spacing: under a third of the 10 mm finger
    thickness, 7 cells across the 22 mm pad, above D435 depth noise at 0.3-0.8 m (0.4-2.7 mm)."""
    collision_voxel_m: float = Field(0.005, gt=0.0, le=0.02)
    """[choice] spacing of the collision cloud: half the 10 mm finger thickness, so a surface
    crossing a finger leaves a point inside it."""
    plane_distance_m: float = Field(0.005, gt=0.0, le=0.05)
    """[choice] RANSAC inlier band and the height below which a point is support: 2.5 sigma of D435
    depth noise at 0.7 m (sigma = 2 mm, Intel's RMS formula); a 7 mm phone still stands out of it
    (and is then found thin), a spoon's 3 mm handle does not."""
    min_object_height_m: float = Field(0.02, ge=0.0, le=0.5)
    """Objects lower than this get no grasp [diss. 8.3.2: group-1 objects, "less than 2 cm",
    for which Contact-GraspNet found none; sec. 2.2: "a thin cell phone lying on a table"]."""
    table_clearance_m: float = Field(0.003, ge=0.0, le=0.05)
    """[choice] lowest gripper corner above the fitted support: covers the plane fit error of a few
    mm at the image edge (the simulated arm refuses to go below -1 mm)."""
    finger_clearance_m: float = Field(0.004, ge=0.0, le=0.02)
    """[choice] opening beyond the contacts per finger: pose error from depth noise and calibration,
    so a finger does not land on the object while approaching. Contacts may be up to
    stroke - 2 x this apart (77 mm)."""
    min_contact_width_m: float = Field(0.002, ge=0.0, le=0.08)
    """[choice] narrowest graspable part: below one cell, so that a cup's 3 mm wall (one cell of
    the height map) still gives a rim grasp with one finger inside."""
    approach_sweep_m: float = Field(PREGRASP_DISTANCE_M, ge=0.0, le=0.5)
    """The gripper moves straight along its approach over this last stretch (the arm description's
    pre-grasp distance, services/core/arm.py [diss. 7.2]): the boxes are swept back by it."""
    friction_coefficient: float = Field(0.5, gt=0.0, le=2.0)
    """[choice] mu of the friction cone: a cautious value for household plastic, cardboard and glass
    on the 2F-85's pads (cone half-angle 26.6 deg)."""
    contact_band_m: float = Field(0.004, gt=0.0, le=0.02)
    """[choice] surface within this of the pad at contact counts as the contact patch: pad
    compliance plus depth noise."""
    min_patch_points: int = Field(3, ge=1)
    """[choice] each finger needs this many surface points in its patch: one noisy point is no contact."""
    seeds: int = Field(64, ge=1, le=10_000)
    """[choice] first contacts sampled per detection; each gives two partners (the most antipodal
    and the nearest), so up to twice as many contact pairs."""
    approaches: int = Field(24, ge=1, le=360)
    """[choice] approach directions per contact pair, evenly about the contact line (15 deg apart;
    Table 5.1's narrowest band is 10-20 deg wide), the first one as close to straight down as the
    line allows."""
    max_grasps: int = Field(64, ge=1, le=10_000)
    """[choice] at most this many grasps returned ("dozens", as the network gives: sec. 5)."""
    nms_distance_m: float = Field(0.005, ge=0.0)
    """[choice] two grasps whose contact centres are closer than this ..."""
    nms_angle_deg: float = Field(15.0, ge=0.0, le=180.0)
    """[choice] ... and whose approach and closing axes differ by less than this are one grasp."""
    random_seed: int = Field(0, ge=0)
    """Seed of the contact sampling and of RANSAC: the same frame gives the same grasps."""

    @model_validator(mode="after")
    def _consistent(self) -> "AntipodalConfig":
        if self.finger_clearance_m < self.collision_voxel_m / 2:
            raise ValueError(f"finger_clearance_m ({self.finger_clearance_m}) must be >= collision_voxel_m / 2 "
                             f"({self.collision_voxel_m / 2}), or the object's own contact points would "
                             f"land in the finger boxes")
        return self


@dataclass(frozen=True)
class Detection:
    """What one detection found: the grasps and, when there are none, why."""

    grasps: list[GraspCandidate]
    reason: NoGraspReason
    mask_side_px: int
    support: SupportPlane | None = None
    object_height_m: float | None = None
    counts: dict[str, int] = field(default_factory=dict)
    """Candidates left after each stage: pairs, poses, table, closing, collision, nms."""


# --- support plane ------------------------------------------------------------------------------------


def table_frame(support: SupportPlane, origin_cam: np.ndarray) -> np.ndarray:
    """T_cam_table: z = the support normal (up), origin = ``origin_cam`` dropped onto the plane,
    x = the camera's x axis in the plane (any horizontal axis would do)."""
    z = support.normal
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    if np.linalg.norm(x) < 1e-3:             # camera x along the normal: use its y instead
        x = np.array([0.0, 1.0, 0.0]) - z[1] * z
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = origin_cam - support.height_m(origin_cam) * z
    return T


# --- height map completion ------------------------------------------------------------------------------


@dataclass(frozen=True)
class HeightMap:
    """Max height above the support per cell of the table frame's xy grid; labels: connected objects."""

    cell_m: float
    origin_ij: np.ndarray          # grid index of cell (0, 0)
    height_m: np.ndarray           # (I, J), 0 where nothing stands
    labels: np.ndarray             # (I, J) int, 0 = support, k = object k

    def cells_of(self, points_table: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(i, j) grid indices of points, clipped to the grid."""
        ij = np.floor(points_table[:, :2] / self.cell_m).astype(np.int64) - self.origin_ij
        return (np.clip(ij[:, 0], 0, self.height_m.shape[0] - 1), np.clip(ij[:, 1], 0, self.height_m.shape[1] - 1))

    def centers(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """(N, 2) xy of cell centres in the table frame."""
        return (np.column_stack([i, j]) + self.origin_ij + 0.5) * self.cell_m


def build_heightmap(points_table: np.ndarray, cell_m: float, floor_m: float) -> HeightMap | None:
    """The height map of the points higher than ``floor_m``; None if there are none."""
    above = points_table[points_table[:, 2] > floor_m]
    if len(above) == 0:
        return None
    ij = np.floor(above[:, :2] / cell_m).astype(np.int64)
    origin = ij.min(0) - 2                                  # free cells on every side: walls have neighbours
    shape = tuple(ij.max(0) - origin + 3)
    height = np.zeros(shape)
    np.maximum.at(height, tuple((ij - origin).T), above[:, 2])
    height = ndimage.grey_closing(height, size=(3, 3))     # fill one-cell holes (sensor dropouts)
    height[[0, -1], :] = height[:, [0, -1]] = 0.0          # the border ring stays free
    # Low cells enclosed by an object (a cup's or bowl's inside, a handle's loop) belong to it.
    occupied = ndimage.binary_fill_holes(height > floor_m)
    labels, _ = ndimage.label(occupied, structure=np.ones((3, 3), dtype=bool))
    sizes = np.bincount(labels.ravel())
    small = sizes < MIN_COMPONENT_CELLS
    small[0] = False
    labels[small[labels]] = 0
    height[labels == 0] = 0.0
    return HeightMap(cell_m, origin, height, labels)


def surface_points(hm: HeightMap, T_cam_table: np.ndarray, frame: RGBD) -> tuple[np.ndarray, np.ndarray]:
    """Surface of the height map's solid columns in the table frame: one point per cell on every top
    and one per cell of wall height on every step down. Returns (points (N, 3), labels (N,)).

    A wall stands where a cell is higher than its neighbour, but only where the top's continuation
    (the neighbour cell at this cell's height) projects inside the image: otherwise the object may
    simply go on out of view."""
    i, j = np.nonzero(hm.labels)
    h = hm.height_m[i, j]
    xy = hm.centers(i, j)
    top = h > 0                                   # an enclosed cell nothing was seen in has no top
    points = [np.column_stack([xy[top], h[top]])]
    labels = [hm.labels[i[top], j[top]]]
    cell = hm.cell_m
    for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        h_next = hm.height_m[i + di, j + dj]
        drop = h - h_next
        continuation = np.column_stack([xy + cell * np.array([di, dj]), h])
        wall = (drop > cell / 2) & _in_view(continuation, T_cam_table, frame)
        n_pts = np.maximum(1, np.round(drop[wall] / cell)).astype(np.int64)
        step = np.repeat(drop[wall] / n_pts, n_pts)
        k = np.arange(n_pts.sum()) - np.repeat(np.cumsum(n_pts) - n_pts, n_pts)   # 0..n-1 per wall cell
        wall_xy = np.repeat(xy[wall] + 0.5 * cell * np.array([di, dj]), n_pts, axis=0)
        wall_z = np.repeat(h_next[wall], n_pts) + (k + 0.5) * step
        points.append(np.column_stack([wall_xy, wall_z]))
        labels.append(np.repeat(hm.labels[i[wall], j[wall]], n_pts))
    return np.concatenate(points), np.concatenate(labels)


def _in_view(points_table: np.ndarray, T_cam_table: np.ndarray, frame: RGBD) -> np.ndarray:
    p = _apply(T_cam_table, points_table)
    u, v = _project(p, frame)
    k = frame.intrinsics
    m = BORDER_MARGIN_PX
    return (p[:, 2] > 0) & (u >= m) & (u < k.width_px - m) & (v >= m) & (v < k.height_px - m)


def _project(points_cam: np.ndarray, frame: RGBD) -> tuple[np.ndarray, np.ndarray]:
    k = frame.intrinsics
    z = np.where(points_cam[..., 2] > 1e-9, points_cam[..., 2], 1e-9)
    return k.fx_px * points_cam[..., 0] / z + k.cx_px, k.fy_px * points_cam[..., 1] / z + k.cy_px


def _apply(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Points (..., 3) in frame b expressed in frame a."""
    return points_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def segment_crosses_square(a_px: tuple[np.ndarray, np.ndarray], b_px: tuple[np.ndarray, np.ndarray],
                           center_px: tuple[int, int], half_px: float) -> np.ndarray:
    """Whether the image segments a -> b ((u, v) arrays) pass through the square of half side
    ``half_px`` around ``center_px`` (Liang-Barsky clipping, vectorized)."""
    (au, av), (bu, bv) = a_px, b_px
    du, dv = bu - au, bv - av
    t0, t1 = np.zeros_like(au, dtype=float), np.ones_like(au, dtype=float)
    ok = np.ones(np.shape(au), dtype=bool)
    cu, cv = center_px
    for p, q in ((-du, au - (cu - half_px)), (du, (cu + half_px) - au),
                 (-dv, av - (cv - half_px)), (dv, (cv + half_px) - av)):
        parallel = p == 0
        ok &= ~(parallel & (q < 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(parallel, 0.0, q / np.where(parallel, 1.0, p))
        t0 = np.where(~parallel & (p < 0), np.maximum(t0, t), t0)
        t1 = np.where(~parallel & (p > 0), np.minimum(t1, t), t1)
    return ok & (t0 <= t1)


def _downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    if len(points) == 0:
        return points.reshape(0, 3)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(cloud.voxel_down_sample(voxel_m).points)


def _normals(points: np.ndarray, radius_m: float) -> np.ndarray:
    """Unit normals (unsigned: antipodality only needs the normal line) by open3d's local PCA."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=NORMAL_MAX_NN))
    return np.asarray(cloud.normals)


# --- collision ---------------------------------------------------------------------------------------------


def collision_free(T_table_gripper: np.ndarray, opening_m: np.ndarray, obstacles_table: np.ndarray,
                   *, clearance_m: float, gripper: Gripper2F85 = GRIPPER, sweep_m: float = 0.0,
                   between_fingers_table: np.ndarray | None = None) -> np.ndarray:
    """(K,) True where the gripper at poses T_table_gripper (K, 4, 4) with openings (K,) hits nothing.

    All in the table frame (support plane z = 0, z up). Collision: a body (fingers at the opening,
    housing, forearm; swept back ``sweep_m`` along the approach) lower than ``clearance_m`` above the
    support, an obstacle point inside a body, or a ``between_fingers_table`` point (a neighbour)
    inside the closing region V_gr (eq. 6.8) narrowed to the opening."""
    T = np.asarray(T_table_gripper, float).reshape(-1, 4, 4)
    opening = np.broadcast_to(np.asarray(opening_m, float), (len(T),))
    boxes = gripper_boxes(opening, sweep_m=sweep_m, gripper=gripper)
    free = lowest_point_m(T, boxes) >= clearance_m
    if len(obstacles_table) and free.any():
        free[free] = ~any_point_in_boxes(T[free], obstacles_table, boxes.take(free))
    if between_fingers_table is not None and len(between_fingers_table) and free.any():
        region = gripper.grasp_region()
        lo = np.tile(np.array(region.lo, float), (len(T), 1, 1))
        hi = np.tile(np.array(region.hi, float), (len(T), 1, 1))
        lo[:, 0, 0], hi[:, 0, 0] = -opening / 2, opening / 2
        closing = GripperBoxes(lo[free], hi[free], ("closing_region",))
        free[free] = ~any_point_in_boxes(T[free], between_fingers_table, closing)
    return free


# --- the detector -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Scene:
    """The prepared geometry of one request, in the table frame (support z = 0, z up)."""

    frame: RGBD
    T_cam_table: np.ndarray
    mask_px: tuple[tuple[int, int], int]   # (selected pixel, half side)
    ray_origin: np.ndarray                 # the camera centre
    ray_dir: np.ndarray                    # unit direction of the selected pixel's ray
    obj: np.ndarray                        # (M, 3) surface of the selected object, cell spacing
    normals: np.ndarray                    # (M, 3) unsigned unit normals of obj
    obstacles: np.ndarray                  # (N, 3) every object's surface, collision spacing
    neighbours: np.ndarray                 # (K, 3) the other objects' surface, collision spacing
    com: np.ndarray                        # (3,) the selected object's centre of mass


@dataclass(frozen=True)
class _Poses:
    """Gripper poses about P contact pairs: A approach angles each."""

    T: np.ndarray          # (P, A, 4, 4) T_table_gripper
    centers: np.ndarray    # (P, 3) midpoints of the contact pairs
    axes: np.ndarray       # (P, 3, 3) columns: contact line x, a0 (most downward approach), b0 = x cross a0
    psi: np.ndarray        # (A,) approach angle about x from a0
    flips: np.ndarray      # (P, A) x and y were negated to keep y_G up


_NO_POSES = _Poses(np.zeros((0, 0, 4, 4)), np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0), np.zeros((0, 0), bool))


class AntipodalDetector(GraspDetector):
    """Antipodal grasps on the completed cloud inside the square mask of sec. 5.1 (module docstring)."""

    name: ClassVar[str] = "antipodal"

    def __init__(self, *, config: AntipodalConfig | None = None, gripper: Gripper2F85 = GRIPPER):
        self.config = config or AntipodalConfig()
        self.gripper = gripper

    @classmethod
    def from_config(cls, config: AntipodalConfig) -> "AntipodalDetector":
        return cls(config=config)

    def _detect(self, frame: RGBD, selected_px: tuple[int, int],
                scene_points_cam: np.ndarray | None) -> list[GraspCandidate]:
        return self._run(frame, selected_px, scene_points_cam).grasps

    def detect_report(self, frame: RGBD, selected_px: tuple[float, float], *,
                      scene_points_cam: np.ndarray | None = None) -> Detection:
        """Like ``detect``, with the reason when there is no grasp and the counts per stage."""
        px = check_request(frame, selected_px, scene_points_cam)
        return self._run(frame, px, scene_points_cam)

    # -- the pipeline --
    def _run(self, frame: RGBD, px: tuple[int, int], scene_points_cam: np.ndarray | None) -> Detection:
        cfg = self.config
        side_px = mask_side_px(frame, px, cfg.mask_side_m)
        mask_cam = frame.points_cam(square_mask(frame.shape, px, side_px))
        click_cam = frame.deproject(px[0], px[1], float(np.median(mask_cam[:, 2])))   # on the selected ray
        scene = frame.points_cam() if scene_points_cam is None else np.asarray(scene_points_cam, float)
        scene = scene[np.linalg.norm(scene - click_cam, axis=1) <= self._crop_radius_m()]

        # The plane under the clicked object, as vision's segmentation at the click fits it.
        support = fit_support_under_click(scene, click_cam, distance_m=cfg.plane_distance_m,
                                          T_base_cam=frame.T_base_cam, seed=cfg.random_seed)
        if support is None:
            return Detection([], NoGraspReason.NO_SUPPORT, side_px)
        T_cam_table = table_frame(support, click_cam)
        T_table_cam = np.linalg.inv(T_cam_table)
        hm = build_heightmap(_apply(T_table_cam, scene), cfg.cell_m, cfg.plane_distance_m)
        if hm is None:
            return Detection([], NoGraspReason.NOTHING_SELECTED, side_px, support)
        labels_at_mask = hm.labels[hm.cells_of(_apply(T_table_cam, mask_cam))]
        if (labels_at_mask > 0).mean() < MIN_OBJECT_MASK_FRACTION:
            return Detection([], NoGraspReason.NOTHING_SELECTED, side_px, support)
        target = int(np.bincount(labels_at_mask[labels_at_mask > 0]).argmax())
        height = float(hm.height_m[hm.labels == target].max())
        if height < cfg.min_object_height_m:
            return Detection([], NoGraspReason.THIN_OBJECT, side_px, support, height)

        surface, surface_labels = surface_points(hm, T_cam_table, frame)
        obj = surface[surface_labels == target]
        neighbours = _downsample(surface[surface_labels != target], cfg.collision_voxel_m)
        scene_geometry = _Scene(
            frame=frame, T_cam_table=T_cam_table, mask_px=(px, side_px // 2),
            ray_origin=T_table_cam[:3, 3], ray_dir=T_table_cam[:3, :3] @ (click_cam / np.linalg.norm(click_cam)),
            obj=obj, normals=_normals(obj, NORMAL_RADIUS_CELLS * cfg.cell_m),
            obstacles=np.concatenate([_downsample(obj, cfg.collision_voxel_m), neighbours]),
            neighbours=neighbours, com=_center_of_mass(hm, target))
        counts: dict[str, int] = {}
        grasps = self._evaluate(scene_geometry, self._sample_poses(scene_geometry, counts), counts)
        reason = NoGraspReason.NONE if grasps else NoGraspReason.NO_GRASP_FOUND
        return Detection(grasps, reason, side_px, support, height, counts)

    def _crop_radius_m(self) -> float:
        """Farthest a gripper body can reach from the click: the swept boxes' farthest corner from the
        contact centre, plus a stroke and the mask (the contact line crosses the mask)."""
        g, cfg = self.gripper, self.config
        swept = gripper_boxes(g.stroke_m, sweep_m=cfg.approach_sweep_m, gripper=g)
        lo, hi = swept.lo, swept.hi
        center = np.array([0.0, 0.0, g.contact_center_z_m])
        reach = np.linalg.norm(np.maximum(np.abs(lo - center), np.abs(hi - center)), axis=-1).max()
        return float(reach + g.stroke_m + cfg.mask_side_m)

    def _sample_poses(self, sc: _Scene, counts: dict[str, int]) -> _Poses:
        """The best antipodal partner of each seed (contact line crossing the mask), turned about the line."""
        cfg, g = self.config, self.gripper
        rng = np.random.default_rng(cfg.random_seed)
        max_width = g.stroke_m - 2 * cfg.finger_clearance_m
        obj, normals = sc.obj, sc.normals
        rel = obj - sc.ray_origin
        ray_dist = np.linalg.norm(rel - (rel @ sc.ray_dir)[:, None] * sc.ray_dir, axis=1)
        # A contact line that crosses the mask has both ends within a stroke of the selected ray.
        region = np.flatnonzero(ray_dist <= max_width + cfg.mask_side_m)
        counts["pairs"] = 0
        if len(region) < 2:
            return _NO_POSES
        seeds = rng.choice(region, min(cfg.seeds, len(region)), replace=False)
        p_r, n_r = obj[region], normals[region]
        cos_cone = math.cos(math.atan(cfg.friction_coefficient))
        d = p_r[None] - obj[seeds][:, None]                      # (S, M, 3) seed -> partner
        length = np.linalg.norm(d, axis=-1)
        u = d / np.maximum(length, 1e-12)[..., None]
        # Antipodal: the contact line inside both friction cones (normals are unsigned).
        align = np.minimum(np.abs((u * normals[seeds][:, None]).sum(-1)), np.abs((u * n_r[None]).sum(-1)))
        ok = (length >= cfg.min_contact_width_m) & (length <= max_width) & (align >= cos_cone)
        s_idx, m_idx = np.nonzero(ok)
        ok[s_idx, m_idx] = segment_crosses_square(_project(_apply(sc.T_cam_table, obj[seeds[s_idx]]), sc.frame),
                                                  _project(_apply(sc.T_cam_table, p_r[m_idx]), sc.frame), *sc.mask_px)
        # Two partners per seed: the best antipodal one (on a convex part, across the whole object) and the
        # nearest one (across the thinnest part: a cup's wall, a handle) - the classic sampler's first exit.
        rows = np.arange(len(seeds))
        best = np.where(ok, align, -1.0).argmax(1)
        nearest = np.where(ok, length, np.inf).argmin(1)
        pick_seed = np.r_[rows, rows]
        pick = np.r_[best, nearest]
        has = ok[pick_seed, pick]
        pick_seed, pick = pick_seed[has], pick[has]
        x_axis = u[pick_seed, pick]
        center = (obj[seeds[pick_seed]] + p_r[pick]) / 2
        # Seeds close together find the same pair: keep one of each (their approaches would coincide).
        unique = _nms(align[pick_seed, pick], center, x_axis, x_axis, cfg.nms_distance_m,
                      math.radians(cfg.nms_angle_deg))
        x_axis, center = x_axis[unique], center[unique]
        # Approaches about each contact line; psi = 0 is the most downward one the line allows.
        down = np.array([0.0, 0.0, -1.0])
        a0 = down - (x_axis @ down)[:, None] * x_axis
        keep = np.linalg.norm(a0, axis=1) > 1e-3                 # a vertical contact line has the table in its way
        x_axis, center, a0 = x_axis[keep], center[keep], a0[keep]
        counts["pairs"] = len(center)
        if len(center) == 0:
            return _NO_POSES
        a0 /= np.linalg.norm(a0, axis=1)[:, None]
        b0 = np.cross(x_axis, a0)
        psi = 2 * np.pi * np.arange(cfg.approaches) / cfg.approaches
        z = np.cos(psi)[None, :, None] * a0[:, None] + np.sin(psi)[None, :, None] * b0[:, None]
        x = np.broadcast_to(x_axis[:, None], z.shape)
        y = np.cross(z, x)
        flip = y[..., 2] < 0                     # y_G up: the wrist camera above (the fingers are symmetric)
        x, y = np.where(flip[..., None], -x, x), np.where(flip[..., None], -y, y)
        T = np.zeros(z.shape[:2] + (4, 4))
        T[..., :3, 0], T[..., :3, 1], T[..., :3, 2] = x, y, z
        T[..., :3, 3] = center[:, None] - g.contact_center_z_m * z   # the contacts at d_c in G (eq. 6.7)
        T[..., 3, 3] = 1.0
        counts["poses"] = int(T.shape[0] * T.shape[1])
        return _Poses(T, center, np.stack([x_axis, a0, b0], -1), psi, flip)

    def _evaluate(self, sc: _Scene, poses: _Poses, counts: dict[str, int]) -> list[GraspCandidate]:
        """Contacts, width, collisions and score of every pose; the survivors after NMS, best first."""
        cfg, g = self.config, self.gripper
        if poses.T.size == 0:
            return []
        T_all, centers, axes, psi, flips = poses.T, poses.centers, poses.axes, poses.psi, poses.flips
        obj, normals = sc.obj, sc.normals
        n_pairs, n_app = T_all.shape[:2]
        # Clear of the support first: it needs no points and removes most poses from below. Housing and
        # forearm; and the fingers' mid-plane x = 0, since one finger is always at least that low
        # whatever the opening.
        body = gripper_boxes(0.0, sweep_m=cfg.approach_sweep_m, gripper=g).pick(["housing", "forearm", "finger_pos_x"])
        lo, hi = body.lo.copy(), body.hi.copy()
        lo[:, 2, 0] = hi[:, 2, 0] = 0.0
        body = GripperBoxes(lo, hi, ("housing", "forearm", "finger_mid_plane"))
        body_ok = (lowest_point_m(T_all.reshape(-1, 4, 4), body) >= cfg.table_clearance_m).reshape(n_pairs, n_app)
        counts["table"] = int(body_ok.sum())

        # What the fingers would close on: the object's extent inside V_gr (eq. 6.8), pair by pair.
        # In the pair's frame (contact line x, a0, b0 about its centre) the approaches are turns by psi
        # about x: x_G = +-q_x does not depend on psi, (y_G, z_G - d_c) is (q_a, q_b) turned by psi.
        region = g.grasp_region()
        r_lo, r_hi = np.array(region.lo), np.array(region.hi)
        d_c = g.contact_center_z_m
        r_yz = float(np.hypot(max(abs(r_lo[1]), r_hi[1]), max(abs(r_lo[2] - d_c), abs(r_hi[2] - d_c))))
        cos_cone = math.cos(math.atan(cfg.friction_coefficient))
        tree = cKDTree(obj)
        rows = []
        for p in np.flatnonzero(body_ok.any(1)):
            sel = body_ok[p]
            Tp = T_all[p, sel]
            idx = np.asarray(tree.query_ball_point(centers[p], np.hypot(r_hi[0], r_yz)), dtype=np.int64)
            q = ((obj[idx] - centers[p]) @ axes[p]).astype(np.float32)        # (m, 3) in (x, a0, b0)
            near = (np.abs(q[:, 0]) <= r_hi[0]) & (np.hypot(q[:, 1], q[:, 2]) <= r_yz)
            q, n_local = q[near], normals[idx[near]].astype(np.float32)
            cos_p = np.cos(psi[sel]).astype(np.float32)[:, None]
            sin_p = np.sin(psi[sel]).astype(np.float32)[:, None]
            sign = np.where(flips[p, sel], -1.0, 1.0).astype(np.float32)[:, None]
            x = sign * q[:, 0]                                                    # (a, m)
            y = sign * (q[:, 1] * sin_p - q[:, 2] * cos_p)
            z = q[:, 1] * cos_p + q[:, 2] * sin_p + d_c
            inside = ((x >= r_lo[0]) & (x <= r_hi[0]) & (y >= r_lo[1]) & (y <= r_hi[1])
                      & (z >= r_lo[2]) & (z <= r_hi[2]))
            x_min = np.where(inside, x, np.inf).min(1)
            x_max = np.where(inside, x, -np.inf).max(1)
            align = np.abs(n_local @ axes[p][:, 0])                             # |n . x_G|, the same for every psi
            # The patch a pad bears on: surface at the pad (within the band) whose normal is inside the cone.
            in_cone = inside & (align >= cos_cone)
            margin = np.clip((align - cos_cone) / (1 - cos_cone), 0, 1)
            sides = []
            for band, x_end in ((in_cone & (x <= x_min[:, None] + cfg.contact_band_m), x_min),
                                (in_cone & (x >= x_max[:, None] - cfg.contact_band_m), x_max)):
                count = band.sum(1)
                per = np.maximum(count, 1)
                # the contact: on the pad plane, at the patch's centre along y and z
                sides.append((count, (margin * band).sum(1) / per,
                              np.column_stack([x_end, (y * band).sum(1) / per, (z * band).sum(1) / per])))
            rows.append((Tp, x_min, x_max, *zip(*sides)))
        if not rows:
            return []
        T = np.concatenate([r[0] for r in rows])
        x_min, x_max = np.concatenate([r[1] for r in rows]), np.concatenate([r[2] for r in rows])
        patch_n = np.stack([np.concatenate([r[3][s] for r in rows]) for s in (0, 1)], 1)
        patch_margin = np.stack([np.concatenate([r[4][s] for r in rows]) for s in (0, 1)], 1)
        contacts_G = np.stack([np.concatenate([r[5][s] for r in rows]) for s in (0, 1)], 1)
        width = x_max - x_min
        ok = (np.isfinite(width) & (width >= cfg.min_contact_width_m)
              & (width <= g.stroke_m - 2 * cfg.finger_clearance_m)
              & (patch_n.min(1) >= cfg.min_patch_points))
        antipodality = patch_margin.min(1)
        ok &= antipodality > 0
        # Sec. 5.1's mask: keep the grasps whose fingers close across the selected square.
        contacts_table = np.matmul(contacts_G, T[:, :3, :3].transpose(0, 2, 1)) + T[:, None, :3, 3]
        ok &= segment_crosses_square(_project(_apply(sc.T_cam_table, contacts_table[:, 0]), sc.frame),
                                     _project(_apply(sc.T_cam_table, contacts_table[:, 1]), sc.frame), *sc.mask_px)
        counts["closing"] = int(ok.sum())
        T, width, x_min, x_max = T[ok], width[ok], x_min[ok], x_max[ok]
        antipodality, patch_n, contacts_G = antipodality[ok], patch_n[ok], contacts_G[ok]
        if len(T) == 0:
            return []

        # Centre the pose between the contacts, open by the clearance, check every body.
        shift = (x_min + x_max) / 2
        T = T.copy()
        T[:, :3, 3] += shift[:, None] * T[:, :3, 0]
        opening = np.minimum(width + 2 * cfg.finger_clearance_m, g.stroke_m)
        free = collision_free(T, opening, sc.obstacles, clearance_m=cfg.table_clearance_m, gripper=g,
                              sweep_m=cfg.approach_sweep_m, between_fingers_table=sc.neighbours)
        counts["collision"] = int(free.sum())
        T, width, opening, shift = T[free], width[free], opening[free], shift[free]
        antipodality, patch_n, contacts_G = antipodality[free], patch_n[free], contacts_G[free]
        if len(T) == 0:
            return []

        contacts_G = contacts_G - shift[:, None, None] * np.array([1.0, 0.0, 0.0])
        contacts_table = np.matmul(contacts_G, T[:, :3, :3].transpose(0, 2, 1)) + T[:, None, :3, 3]
        pad_area = g.finger_width_m * g.finger_length_m
        contact_area = np.clip(patch_n.min(1) * cfg.cell_m ** 2 / pad_area, 0, 1)
        lever = sc.com - contacts_table.mean(1)
        x_G = T[:, :3, 0]
        arm = np.abs(lever[:, 0] * x_G[:, 1] - lever[:, 1] * x_G[:, 0])   # |(r x g_hat) . x_G|, g_hat = -z
        balance = np.exp(-arm / (g.finger_width_m / 2))
        score = antipodality * contact_area * balance

        keep = _nms(score, contacts_table.mean(1), T[:, :3, 2], T[:, :3, 0], cfg.nms_distance_m,
                    math.radians(cfg.nms_angle_deg), limit=cfg.max_grasps)
        counts["nms"] = len(keep)
        T_cam = np.matmul(sc.T_cam_table, T[keep])
        contacts_cam = _apply(sc.T_cam_table, contacts_table[keep])
        return [GraspCandidate(T_cam_gripper=T_cam[i], width_m=float(opening[k]), contact_width_m=float(width[k]),
                               score=float(score[k]), contacts_cam=contacts_cam[i],
                               terms={"antipodality": float(antipodality[k]), "contact_area": float(contact_area[k]),
                                      "balance": float(balance[k])})
                for i, k in enumerate(keep)]


def _center_of_mass(hm: HeightMap, label: int) -> np.ndarray:
    """The object's centre of mass in the table frame, for uniform density in its height-map columns."""
    i, j = np.nonzero(hm.labels == label)
    h = hm.height_m[i, j]
    xy = hm.centers(i, j)
    return np.r_[(xy * h[:, None]).sum(0) / h.sum(), (h * h / 2).sum() / h.sum()]


def _nms(score: np.ndarray, center: np.ndarray, approach: np.ndarray, closing: np.ndarray,
         distance_m: float, angle_rad: float, limit: int | None = None) -> list[int]:
    """Indices of the grasps kept, best first (at most ``limit``): a grasp is dropped when a better one
    has its contact centre within ``distance_m`` and its approach and closing axes (sign-free) within
    ``angle_rad``."""
    order = np.argsort(-score, kind="stable")
    cos_a = math.cos(angle_rad)
    alive = np.ones(len(order), dtype=bool)
    c, a, x = center[order], approach[order], closing[order]
    kept: list[int] = []
    for r in range(len(order)):
        if not alive[r]:
            continue
        kept.append(int(order[r]))
        if limit is not None and len(kept) >= limit:
            break
        d = c - c[r]
        same = ((np.einsum("ij,ij->i", d, d) < distance_m ** 2) & (a @ a[r] > cos_a) & (np.abs(x @ x[r]) > cos_a))
        alive &= ~same
    return kept

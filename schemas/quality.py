"""The refine service's queries: ``refine/quality`` (chapter 3) and ``refine/grasp`` (chapter 6).

Scores N planar grasp poses on one object silhouette with the object-movement quality measure.
Pixel coordinates: x = image column, y = image row; theta is the angle of the closing direction
from the image +x axis towards +y (``services.refine.quality``).
"""
from __future__ import annotations

import numpy as np
from pydantic import Field

from schemas.arrays import Array
from schemas.base import Message, Struct
from schemas.geometry import Plane, Pose
from schemas.grasp import Grasp
from schemas.sensing import Intrinsics, PointCloud

#: Most poses one request may score (about 0.1 to 1 s of work); larger sets are split by the caller.
MAX_POSES_PER_REQUEST = 200_000


class QualityRequest(Message):
    schema_name = "hitl.QualityRequest"
    schema_version = 1

    silhouette: Array(np.uint8, (None, None))
    """(H, W) binary object mask: 0 = background, one nonzero value (1 or 255) = object."""
    poses_px: Array(np.float64, (None, 3))
    """(N, 3) poses (x_px, y_px, theta_rad); centres inside the image."""
    open_width_px: float = Field(gt=1)
    """r: the open gripper's width projected into the image (> 1 px: a grasp line needs a point)."""
    finger_width_px: float = Field(gt=0)
    """w: the finger width projected into the image."""
    n_lines: int = Field(ge=1)
    """n: grasp lines per finger, in [1, w]."""
    with_lines: bool = False
    """Also return the per-line grasp points, contacts and normals (what drawing needs)."""


class QualityReply(Message):
    """Per pose: the score of eq. (3.21), the indicators and the features of sec. 3.2.2.

    Feature arrays hold NaN where a pose collides or misses (no contact, nothing to measure).
    """

    schema_name = "hitl.QualityReply"
    schema_version = 1

    score: Array(np.float64, (None,))
    """(N,) in [0, 1]; 0 where ``collision`` or ``missing``."""
    collision: Array(np.bool_, (None,))
    """(N,) I_c: a finger end point lies on the object."""
    missing: Array(np.bool_, (None,))
    """(N,) I_m: a finger touches nothing on any line."""
    features: Array(np.float64, (None, 4), finite=False)
    """(N, 4) (D_t as a ratio of r/2, R_r deg, S_a deg, S_f px); NaN where not measurable."""
    feature_scores: Array(np.float64, (None, 4), finite=False)
    """(N, 4) the normalized feature scores of sec. 3.3 in [0, 1]; NaN where not measurable."""
    translation_px: Array(np.float64, (None,), finite=False)
    """(N,) signed offset along the closing direction from the pose centre to the midpoint of the
    primary contacts; NaN where not measurable."""
    line_offset_px: Array(np.float64, (None,))
    """(n,) offset of each grasp line along the finger width (eq. 3.3)."""
    grasp_point_px: Array(np.float64, (None, 2, None, 2), finite=False) | None = None
    """(N, 2, n, 2) image (x, y) of each side's (left, right) outermost grasp point per line; NaN
    where none. Only with ``with_lines``."""
    contact: Array(np.bool_, (None, 2, None)) | None = None
    """(N, 2, n) the grasp point is a primary or secondary contact. Only with ``with_lines``."""
    normal: Array(np.float64, (None, 2, None, 2), finite=False) | None = None
    """(N, 2, n, 2) unit contact normals in image (x, y); NaN where none. Only with ``with_lines``."""


# -- refine/grasp (chapter 6) ---------------------------------------------------------------------

class CameraMask(Struct):
    """A segmentation mask with the camera that saw it (the silhouette of path b1)."""

    mask: Array(np.uint8, (None, None))
    """(H, W) nonzero = object."""
    intrinsics: Intrinsics
    T_base_cam: Pose


class RefineRequest(Message):
    """Refine a grasp against the object and scene clouds (dissertation chapter 6)."""

    schema_name = "hitl.RefineRequest"
    schema_version = 2   # 2: the support plane

    grasp: Grasp | None = None
    """The initial grasp in the base frame; None: refine the universal default top-down grasp
    over the object (path b1 of Fig. 7.1)."""
    object: PointCloud
    """The object's fused cloud, base frame."""
    scene: PointCloud | None = None
    """The scene around it (table, neighbours), base frame."""
    silhouette: CameraMask | None = None
    """Use this mask as the object silhouette instead of projecting the cloud (Algorithm 6.1)."""
    support: Plane | None = None
    """The plane the object stands on, base frame (``SceneReply.support``); None: the refinement fits
    it to the scene cloud. It must lie under the object's points."""


class QualitySummary(Struct):
    """The chapter-3 quality of one pose on its silhouette."""

    score: float = Field(ge=0, le=1)
    collision: bool
    missing: bool
    features: dict[str, float | None]
    """D_t, R_r_deg, S_a_deg, S_f_px; None when not measurable."""


class StagePose(Struct):
    stage: str
    """initial, direction, coarse, depth, finetune or final (eq. 6.2)."""
    pose: Pose
    seconds: float = Field(ge=0)


class CollisionBox(Struct):
    """One of the gripper's collision boxes (fingers, housing, forearm) at a pose, for drawing."""

    name: str
    corners_base: Array(np.float64, (8, 3))


class RefineReply(Message):
    schema_name = "hitl.RefineReply"
    schema_version = 1

    initial: Grasp
    refined: Grasp
    stages: list[StagePose]
    quality_before: QualitySummary | None
    quality_after: QualitySummary | None
    warnings: list[str]
    """low_quality, no_surface_data, collision, ... (services/refine/refinement/result.py)."""
    collision_points: int = Field(ge=0)
    """Cloud points left inside the refined pose's collision boxes."""
    boxes_initial: list[CollisionBox]
    boxes_refined: list[CollisionBox]
    total_s: float = Field(ge=0)
    kept_initial: str | None = None
    """Why the initial grasp came back unrefined (``refined`` equals ``initial``): far_from_object,
    too_few_object_points or no_surface_data (services/refine/refinement/result.py, KeptInitial);
    None when it was refined."""

"""The vision and detect services' queries (chapters 4 and 5)."""
from __future__ import annotations

import numpy as np
from pydantic import Field

from schemas.arrays import Array
from schemas.base import Message, Vector3
from schemas.geometry import Pose
from schemas.grasp import Grasp
from schemas.sensing import PointCloud, RGBDFrame

#: Frames of the batch input voted over (sec. 4.2).
VOTING_FRAMES = 5
MAX_FRAMES = 10

PixelUV = tuple[float, float]


class SegmentRequest(Message):
    """Segment the object at the user's pixel, voted over a burst (sec. 4.2)."""

    schema_name = "hitl.SegmentRequest"
    schema_version = 1

    pixel_uv: PixelUV = Field(strict=False)
    """(u = column, v = row) the user selected, in the frames' image."""
    frames: list[RGBDFrame] = Field(default_factory=list, max_length=MAX_FRAMES)
    """The burst; empty: the vision service captures ``n_frames`` from the hand camera itself."""
    n_frames: int = Field(VOTING_FRAMES, ge=1, le=MAX_FRAMES)
    graspable: list[str] | None = None
    """Class names that may be grasped; None: the service's configured list."""


class SegmentReply(Message):
    schema_name = "hitl.SegmentReply"
    schema_version = 1

    found: bool
    """A graspable object was found near the pixel (False: path b2 of Fig. 7.1)."""
    name: str
    """The voted class name, or ``unknown``."""
    votes: dict[str, float]
    """Votes per class (100 base votes times confidence per frame; an empty frame votes unknown)."""
    mask: Array(np.bool_, (None, None)) | None = None
    """(H, W) the object's voted mask in ``frame``."""
    bbox_px: tuple[int, int, int, int] | None = Field(None, strict=False)
    """(x0, y0, x1, y1) of the mask."""
    frame: RGBDFrame | None = None
    """The frame the mask belongs to (the silhouette's camera)."""


class SceneRequest(Message):
    """Fuse hand-camera views into object and scene clouds in the base frame (sec. 4.3)."""

    schema_name = "hitl.SceneRequest"
    schema_version = 1

    views: list[RGBDFrame] = Field(min_length=1, max_length=4)
    pixel_uv: PixelUV = Field(strict=False)
    """The selected pixel in ``views[0]``: the crop is centred on its 3-D point."""
    mask: Array(np.bool_, (None, None)) | None = None
    """The object's mask in ``views[0]``, when segmentation ran; else the object is the cluster at the point."""


class SceneReply(Message):
    schema_name = "hitl.SceneReply"
    schema_version = 1

    object: PointCloud
    scene: PointCloud
    point_base: Vector3
    """The selected point in B."""
    alignment_residual_m: float | None = None
    """RMS distance between the views after alignment."""


class LocateRequest(Message):
    """Find a known object's pose by point-pair features, voted over a burst (sec. 4.3)."""

    schema_name = "hitl.LocateRequest"
    schema_version = 1

    name: str = Field(min_length=1, max_length=64)
    frames: list[RGBDFrame] = Field(default_factory=list, max_length=MAX_FRAMES)
    """Empty: the vision service captures a burst itself."""
    pixel_uv: PixelUV | None = Field(None, strict=False)
    """Where the user pointed, to pick among several instances."""


class LocateReply(Message):
    schema_name = "hitl.LocateReply"
    schema_version = 1

    found: bool
    T_base_obj: Pose | None = None
    fitness: float = Field(0.0, ge=0, le=1)
    """ICP fitness: the share of model points with a scene point nearby."""
    rmse_m: float | None = None
    accepted: bool = False
    """The fitness passes the service's threshold; the GUI shows it so the user can reject a false match."""
    grasps: list[Grasp] = Field(default_factory=list)
    """The object's stored grasps, in the base frame."""


class DetectRequest(Message):
    """Initial grasps near the selected point (sec. 5.1), filtered and categorized (sec. 5.2)."""

    schema_name = "hitl.DetectRequest"
    schema_version = 1

    frame: RGBDFrame
    pixel_uv: PixelUV = Field(strict=False)
    scene: PointCloud | None = None
    """A fused scene cloud in B for collision checks; None: the frame's own points."""


class DetectReply(Message):
    schema_name = "hitl.DetectReply"
    schema_version = 1

    grasps: list[Grasp]
    """The best grasp per direction category (Algorithm 5.1), best first, in B; empty: no grasp
    (a result, not an error: the orchestrator takes path b)."""
    candidates: int = Field(ge=0)
    """Grasps sampled before filtering."""
    reason: str | None = None
    """Why there is none, when empty."""

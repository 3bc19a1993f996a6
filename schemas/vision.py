"""The vision and detect services' queries (chapters 4 and 5)."""
from __future__ import annotations

import numpy as np
from pydantic import Field

from schemas.arrays import Array
from schemas.base import Message, PixelUV, Vector3
from schemas.geometry import Plane, Pose
from schemas.grasp import Grasp
from schemas.sensing import FrameId, FrameOrId, PointCloud

#: Frames of the batch input voted over (sec. 4.2).
VOTING_FRAMES = 5
MAX_FRAMES = 10



class SegmentRequest(Message):
    """Segment the object at the user's pixel, voted over a burst (sec. 4.2)."""

    schema_name = "hitl.SegmentRequest"
    schema_version = 2   # 2: frames may be given by id

    pixel_uv: PixelUV = Field(strict=False)
    """(u = column, v = row) the user selected, in the frames' image."""
    frames: list[FrameOrId] = Field(default_factory=list, max_length=MAX_FRAMES)
    """The burst, each frame itself or its id; empty: the vision service captures ``n_frames`` from
    the hand camera itself."""
    n_frames: int = Field(VOTING_FRAMES, ge=1, le=MAX_FRAMES)
    graspable: list[str] | None = None
    """Class names that may be grasped; None: the service's configured list."""


class SegmentReply(Message):
    schema_name = "hitl.SegmentReply"
    schema_version = 2   # 2: the frame's id instead of the frame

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
    frame_id: FrameId | None = None
    """The frame the mask belongs to (the silhouette's camera): the caller has it, or asks for it by id."""


class SceneRequest(Message):
    """Fuse hand-camera views into object and scene clouds in the base frame (sec. 4.3)."""

    schema_name = "hitl.SceneRequest"
    schema_version = 2   # 2: views may be given by id

    views: list[FrameOrId] = Field(min_length=1, max_length=4)
    """Each view itself or its id."""
    pixel_uv: PixelUV = Field(strict=False)
    """The selected pixel in ``views[0]``: the crop is centred on its 3-D point."""
    mask: Array(np.bool_, (None, None)) | None = None
    """The object's mask in ``views[0]``, when segmentation ran; else the object is the cluster at the point."""


class SceneReply(Message):
    schema_name = "hitl.SceneReply"
    schema_version = 2   # 2: the support plane

    object: PointCloud
    scene: PointCloud
    point_base: Vector3
    """The selected point in B."""
    alignment_residual_m: float | None = None
    """RMS distance between the views after alignment."""
    support: Plane | None = None
    """The plane the selected object stands on, in B (fitted on the first view's crop round the
    point); None when there is none. Pass it on in ``RefineRequest.support``."""


class LocateRequest(Message):
    """Find a known object's pose by point-pair features, voted over a burst (sec. 4.3)."""

    schema_name = "hitl.LocateRequest"
    schema_version = 2   # 2: frames may be given by id

    name: str = Field(min_length=1, max_length=64)
    """The object's name in the vision service's object database."""
    frames: list[FrameOrId] = Field(default_factory=list, max_length=MAX_FRAMES)
    """The burst (the camera held still), each frame itself or its id; empty: the vision service
    captures a burst itself."""
    pixel_uv: PixelUV | None = Field(None, strict=False)
    """Where the user pointed in ``frames[0]``, to pick among several instances; None: the service
    tries the segmented instances of the right size and keeps the one the model explains best."""


class ObjectsRequest(Message):
    """The names of the known-object database (so that a task for a name is checked before the arm moves)."""

    schema_name = "hitl.ObjectsRequest"
    schema_version = 1


class ObjectsReply(Message):
    schema_name = "hitl.ObjectsReply"
    schema_version = 1

    names: list[str] = Field(max_length=10_000)
    """Every object of the vision service's database, sorted."""


class LocateReply(Message):
    schema_name = "hitl.LocateReply"
    schema_version = 1

    found: bool
    """A pose was computed for an instance in the image (False: ``reason`` says why not)."""
    reason: str = Field("", max_length=1000)
    """Why nothing was found, or why the pose was not accepted; empty when accepted."""
    T_cam_obj: Pose | None = None
    """The object frame O in ``frames[0]``'s camera frame C."""
    T_base_obj: Pose | None = None
    """O in the base frame B."""
    fitness: float = Field(0.0, ge=0, le=1)
    """Share of the cropped scene points within the inlier distance of the posed model."""
    rmse_m: float | None = None
    """RMS distance of those inliers to the model."""
    see_through: float = Field(0.0, ge=0, le=1)
    """Share of the model's camera-facing surface behind which the camera measured something farther."""
    vote_share: float = Field(0.0, ge=0, le=1)
    """PPF votes of the frames agreeing on the pose over all frames' votes (the burst vote of sec. 4.3)."""
    frames_agreeing: int = Field(0, ge=0)
    accepted: bool = False
    """Fitness, RMSE and see-through pass the service's thresholds: a suggestion; the GUI shows the
    posed ``model`` over the scene so that the user can reject a false match (sec. 4.3)."""
    grasps: list[Grasp] = Field(default_factory=list)
    """The object's stored grasps at the found pose, in B, in stored order; their score is the match fitness."""
    model: PointCloud | None = None
    """The object's model points at the found pose in B (the green points of Fig. 4.8)."""
    mask: Array(np.bool_, (None, None)) | None = None
    """(H, W) the crop of ``frames[0]`` the model was matched to."""
    bbox_px: tuple[int, int, int, int] | None = Field(None, strict=False)
    """(x0, y0, x1, y1) of the mask."""
    seconds: float = Field(0.0, ge=0)
    """Time the service spent segmenting and matching."""


class DetectRequest(Message):
    """Initial grasps near the selected point (sec. 5.1), filtered and categorized (sec. 5.2)."""

    schema_name = "hitl.DetectRequest"
    schema_version = 2   # 2: the frame may be given by id

    frame: FrameOrId
    """The frame itself or its id (the detect service asks the vision service's ring for it)."""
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

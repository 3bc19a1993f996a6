"""The orchestrator: one grasping task through the workflow of Fig. 7.1, and its events."""
from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from schemas.arrays import Array
from schemas.base import Message, PixelUV, Struct
from schemas.grasp import Grasp
from schemas.motion import StageTime
from schemas.geometry import Pose
from schemas.quality import CollisionBox
from schemas.sensing import FrameId, Intrinsics, PointCloud

Path = Literal["a", "b1", "b2", "known", "none"]
"""a: detected grasp refined; b1: default grasp refined on the silhouette; b2: assisted velocity
control; known: a known object's stored grasp; none: the task ended before a path was taken."""


class TaskRequest(Message):
    """Grasp the object at a pixel of view pose 0's image, or a known object by name."""

    schema_name = "hitl.TaskRequest"
    schema_version = 1

    pixel_uv: PixelUV | None = Field(None, strict=False)
    """The object at this pixel of view pose 0's image; with ``object_name``, which instance it is."""
    object_name: str | None = Field(None, min_length=1, max_length=64)
    """A known object of the vision service's database (the known-object path)."""
    auto_confirm: bool = False
    """Execute the refined grasp without asking (``hitl pick --yes``)."""
    confirm_timeout_s: float = Field(120.0, gt=0, le=3600)
    assisted: bool = False
    """Go straight to the assisted velocity control (low autonomy mode)."""

    @model_validator(mode="after")
    def _a_target(self) -> "TaskRequest":
        if self.pixel_uv is None and self.object_name is None:
            raise ValueError("give pixel_uv, object_name, or both")
        if self.assisted and self.pixel_uv is None:
            raise ValueError("the assisted velocity control starts from a pixel: give pixel_uv")
        return self


class TaskReply(Message):
    schema_name = "hitl.TaskReply"
    schema_version = 2   # 2: success no longer true on path b2

    task_id: int
    path: Path
    success: bool
    """The gripper holds the object after the lift. Path b2 (the assisted control started: no grasp
    was executed) is never a success; its message says so."""
    message: str
    stages: list[StageTime]
    name: str | None = None
    """The object's class or known name, when vision found it."""
    initial: Grasp | None = None
    refined: Grasp | None = None


class ConfirmRequest(Message):
    """The user's answer to a plan awaiting confirmation."""

    schema_name = "hitl.ConfirmRequest"
    schema_version = 1

    task_id: int
    accept: bool
    """False vetoes the grasp; the task then switches to the assisted velocity control."""


class ConfirmReply(Message):
    schema_name = "hitl.ConfirmReply"
    schema_version = 1

    task_id: int


class CancelRequest(Message):
    """Stop the running task now (the arm brakes)."""

    schema_name = "hitl.CancelRequest"
    schema_version = 1


class CancelReply(Message):
    schema_name = "hitl.CancelReply"
    schema_version = 1

    cancelled: int | None
    """The task that was running, if any."""


class TaskView(Struct):
    """The image a task's pixels and drawings refer to: view pose 0's first frame (fetch its pixels
    by id from ``camera/<cam>/frames``) and where the camera was."""

    frame_id: FrameId
    intrinsics: Intrinsics
    T_base_cam: Pose


class WorkflowEvent(Message):
    """One stage of a task started, finished, failed, or awaits the user (``orchestrator/events``).

    What a GUI draws travels with the stage that produced it: ``view`` with the scan, ``mask`` with
    segment or locate, ``model`` with locate, ``cloud`` and ``scene`` with fuse, the grasps and
    their collision boxes with refine and confirm."""

    schema_name = "hitl.WorkflowEvent"
    schema_version = 2   # 2: stamp_s, view, cloud, scene, status progress

    task_id: int
    stage: str
    """select, scan, detect, segment, fuse, locate, refine, confirm, execute, assist."""
    status: Literal["started", "progress", "done", "failed", "skipped", "awaiting_confirm"]
    """progress: the stage goes on, and says what it has so far (the scan: view 0's image)."""
    seconds: float = Field(0.0, ge=0)
    stamp_s: float = Field(0.0, ge=0)
    """When it was published, seconds since the Unix epoch (0: unknown)."""
    message: str = ""
    path: Path = "none"
    name: str | None = None
    view: TaskView | None = None
    """After the scan: the image every later pixel, mask and drawing of the task refers to."""
    mask: Array(np.bool_, (None, None)) | None = None
    """The object's mask in view 0's image, after segmentation (Fig. 7.2) or locating."""
    model: PointCloud | None = None
    """A located known object's model at its pose in B, drawn over the scene (Fig. 4.8)."""
    cloud: PointCloud | None = None
    """After fusion: the object's cloud in B (both views)."""
    scene: PointCloud | None = None
    """After fusion: the scene around it in B (the collision checks' input, sec. 6.5)."""
    initial: Grasp | None = None
    refined: Grasp | None = None
    boxes_initial: list[CollisionBox] = Field(default_factory=list)
    """Collision boxes of the initial grasp (drawn red in Fig. 7.3)."""
    boxes_refined: list[CollisionBox] = Field(default_factory=list)
    """... and of the refined one (green)."""

"""The motion service: grasp execution, view poses, stop, and the three teleoperation inputs."""
from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.base import Message, PixelUV, Struct
from schemas.grasp import Grasp
from schemas.sensing import RGBDFrame


class StageTime(Struct):
    """How long one stage of a motion or a workflow took."""

    stage: str
    seconds: float = Field(ge=0)
    start_s: float = Field(0.0, ge=0)
    """When it started, seconds after the task (or the motion) began: stages may overlap."""


class ExecuteRequest(Message):
    """Execute a grasp: open, pre-grasp (back along the approach), approach, close, lift."""

    schema_name = "hitl.ExecuteRequest"
    schema_version = 1

    grasp: Grasp
    """In the base frame: ``grasp.pose`` is T_base_gripper at the grasp."""
    lift_m: float = Field(0.1, ge=0, le=0.3)
    """How far to lift the object after closing (sec. 8.3 lifts and holds it for 3 s)."""
    hold_s: float = Field(0.0, ge=0, le=10)
    """How long to hold it up before answering."""


class ExecuteReply(Message):
    schema_name = "hitl.ExecuteReply"
    schema_version = 1

    holding: bool
    """The fingers stopped on something and still hold it after the lift."""
    gripper_width_m: float = Field(ge=0)
    stages: list[StageTime]


class ReleaseRequest(Message):
    """Put the held object down: back down to the grasp it was picked with (the object goes back
    where it was), open, retreat along the approach to the pre-grasp pose. With no grasp to go back
    to (none executed, or the gripper holds nothing), the gripper opens where it is."""

    schema_name = "hitl.ReleaseRequest"
    schema_version = 1


class ReleaseReply(Message):
    schema_name = "hitl.ReleaseReply"
    schema_version = 1

    placed: bool
    """The arm went back down to the remembered grasp pose before opening."""
    message: str
    """What was done, and why not more (no remembered grasp, nothing held)."""
    gripper_width_m: float = Field(ge=0)
    stages: list[StageTime]


class ViewRequest(Message):
    """Move the hand camera to one of the predefined view poses used for scanning."""

    schema_name = "hitl.ViewRequest"
    schema_version = 1

    index: int = Field(ge=0, le=7)


class MotionStopRequest(Message):
    """Stop whatever the motion service is doing and brake the arm now."""

    schema_name = "hitl.MotionStopRequest"
    schema_version = 1


class MotionStopReply(Message):
    schema_name = "hitl.MotionStopReply"
    schema_version = 1

    interrupted: list[str]
    """The operations that were cut short."""


class TeleopInput(Message):
    """The user's three inputs of the assisted velocity control (sec. 7.2), each -1, 0 or 1."""

    schema_name = "hitl.TeleopInput"
    schema_version = 1

    c1: Literal[-1, 0, 1]
    c2: Literal[-1, 0, 1]
    c3: Literal[-1, 0, 1]


class AssistRequest(Message):
    """Start the assisted velocity control (path b2 of Fig. 7.1) on the point the user selected."""

    schema_name = "hitl.AssistRequest"
    schema_version = 2   # 2: the frame carries its frame_id

    frame: RGBDFrame
    """The image the user selected in (its depth de-projects the pixel)."""
    pixel_uv: PixelUV = Field(strict=False)
    """(u = column, v = row) of the selected point."""


class AssistState(Message):
    """What the assisted velocity control is doing; published on ``motion/assist_state``."""

    schema_name = "hitl.AssistState"
    schema_version = 1

    active: bool
    mode: Literal["pregrasp", "direction", "finetune", "final"]
    note: str
    """The one-line hint of the current stage for the GUI."""
    last_switch: str
    """Why the mode last changed."""
    approach: Literal["top-down", "side"] | None = None
    sphere_phi_theta_r: tuple[float, float, float] | None = Field(None, strict=False)
    """G on the virtual sphere around the object point: (phi rad, theta rad, r m)."""

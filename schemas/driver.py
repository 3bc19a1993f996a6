"""What a robot driver offers: camera frames and bursts, arm state and arm commands.

The simulated world (``services/sim``) and a real driver speak exactly these messages on the same
keys (``camera/<cam>/...``, ``arm/...``), so no service can tell them apart. Poses are the gripper
frame G in the base frame B; twists are (vx, vy, vz, wx, wy, wz) of G in B, m/s and rad/s.
"""
from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from schemas.base import Message, Struct, tuple_from_list
from schemas.geometry import Pose
from schemas.sensing import FrameId, RGBDFrame

#: Most frames one capture may return: one second at 30 fps (the vision voting uses 5).
MAX_BURST_FRAMES = 30

Twist = Annotated[tuple[float, float, float, float, float, float], tuple_from_list]


class CaptureRequest(Message):
    """Ask the camera for a burst of consecutive frames."""

    schema_name = "hitl.CaptureRequest"
    schema_version = 1

    n_frames: int = Field(1, ge=1, le=MAX_BURST_FRAMES)


class FramesRequest(Message):
    """Frames by id, from a ring of recent frames (the camera driver's, or the vision service's)."""

    schema_name = "hitl.FramesRequest"
    schema_version = 1

    frame_ids: list[FrameId] = Field(min_length=1, max_length=MAX_BURST_FRAMES)


class RGBDBurst(Message):
    schema_name = "hitl.RGBDBurst"
    schema_version = 2   # 2: frames carry their frame_id

    frames: list[RGBDFrame] = Field(min_length=1, max_length=MAX_BURST_FRAMES)
    """Consecutive frames, oldest first."""


class ArmState(Message):
    """The arm and gripper now. Published at 100 Hz or more on ``arm/state``."""

    schema_name = "hitl.ArmState"
    schema_version = 1

    stamp_s: float = Field(ge=0)
    T_base_gripper: Pose
    """Measured pose of the gripper frame G."""
    T_base_gripper_cmd: Pose
    """Where the controller is taking it now."""
    twist_base: Twist
    """Measured velocity of G in B."""
    mode: Literal["idle", "pose", "velocity"]
    """idle: holding still; pose: moving to a target; velocity: following a velocity command."""
    moving: bool
    at_limit: bool
    """A velocity command was clamped at the workspace boundary."""
    protective_stop: bool
    """The last motion hit something and was stopped; cleared by the next command."""
    gripper_width_m: float = Field(ge=0)
    gripper_width_cmd_m: float = Field(ge=0)
    gripper_force_n: float = Field(ge=0)
    gripper_moving: bool
    object_detected: bool
    """The fingers stopped on something before closing fully."""


class MoveTo(Struct):
    """Move G in a straight line to ``pose`` (frames base -> gripper), at most ``speed_mps``."""

    kind: Literal["move_to"] = "move_to"
    pose: Pose
    speed_mps: float | None = Field(None, gt=0)
    """Default: the driver's limit."""


class Velocity(Struct):
    """Follow ``twist_base`` for ``deadman_s``; without a new command by then the arm brakes."""

    kind: Literal["velocity"] = "velocity"
    twist_base: Twist
    deadman_s: float = Field(gt=0)


class GripperCommand(Struct):
    """``open``, ``close`` (squeeze with ``force_n``), or go to ``width_m``."""

    kind: Literal["gripper"] = "gripper"
    action: Literal["open", "close", "width"]
    width_m: float | None = Field(None, ge=0)
    """Required for ``width``."""
    force_n: float | None = Field(None, gt=0)
    """Grip force; default: the gripper's gentlest setting."""


class Stop(Struct):
    """Brake to a standstill now."""

    kind: Literal["stop"] = "stop"


class ArmCommand(Message):
    """One command to the arm. Bad commands (non-finite, outside the workspace or the stroke,
    too fast) are refused with a typed error and nothing moves."""

    schema_name = "hitl.ArmCommand"
    schema_version = 1

    command: MoveTo | Velocity | GripperCommand | Stop = Field(discriminator="kind")


class ArmCommandReply(Message):
    """The command was accepted; the state right after accepting it."""

    schema_name = "hitl.ArmCommandReply"
    schema_version = 1

    state: ArmState

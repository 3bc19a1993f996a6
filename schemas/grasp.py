"""Grasps for the parallel-jaw gripper (Robotiq 2F-85, geometry in ``services/core/gripper.py``)."""
from __future__ import annotations

from pydantic import Field, model_validator

from schemas.base import Message, Struct
from schemas.geometry import FRAME_GRIPPER, Pose

#: The 2F-85 stroke (m): no grasp can ask for a wider opening. Mirrors services/core/gripper.py,
#: which a test keeps equal (schemas must not import the services).
MAX_OPENING_M = 0.085


class Grasp(Struct):
    """A 6-DoF grasp: the gripper frame G (z approach, x closing) in a named frame, width and score."""

    pose: Pose
    """T_frame_gripper: where the gripper frame G is at the grasp (fingertips around the object)."""
    width_m: float = Field(ge=0, le=MAX_OPENING_M)
    """Opening between the finger pads the grasp needs, metres."""
    score: float = Field(ge=0, le=1)
    """Quality in [0, 1] as its producer defines it (detector confidence or the ch. 3 measure)."""
    category: str | None = Field(default=None, max_length=64)
    """Approach-direction category (Tables 5.1/5.2), when known."""

    @model_validator(mode="after")
    def _gripper_pose(self) -> "Grasp":
        if self.pose.child != FRAME_GRIPPER:
            raise ValueError(f"a grasp pose places the {FRAME_GRIPPER!r} frame, got child {self.pose.child!r}")
        return self


class GraspList(Message):
    """Grasps for one object, best first. Empty means "no grasp" (a result, not an error)."""

    schema_name = "hitl.GraspList"
    schema_version = 1

    grasps: list[Grasp] = Field(max_length=10_000)

"""Poses and frames (DESIGN.md "Frames and units").

Frames are named by strings; the ones the project uses are the constants below. A :class:`Pose`
``T_parent_child`` says where frame ``child`` is, expressed in frame ``parent`` (it maps points
from child to parent coordinates). In code poses are 4x4 homogeneous matrices; on the wire a
position in metres and a unit quaternion (x, y, z, w).
"""
from __future__ import annotations

import numpy as np
from pydantic import Field, field_validator
from scipy.spatial.transform import Rotation

from schemas.base import Coordinate, Message, Quaternion, Struct, Vector3

FRAME_BASE = "base"                      # B: the robot base, z up
FRAME_CAMERA = "camera_optical"          # C: z forward, x right, y down
FRAME_GRIPPER = "gripper"                # G: z approach, x closing direction, y along the finger width

#: How far a quaternion's norm may stray from 1 before it is refused rather than normalized.
QUATERNION_NORM_TOLERANCE = 1e-3


class Pose(Struct):
    """Where frame ``child`` is in frame ``parent``: T_parent_child."""

    parent: str = Field(min_length=1, max_length=64)
    """The frame the pose is expressed in, e.g. ``base``."""
    child: str = Field(min_length=1, max_length=64)
    """The frame being placed, e.g. ``gripper`` or ``camera_optical``."""
    position_m: Vector3
    """Origin of ``child`` in ``parent`` coordinates, metres."""
    orientation_xyzw: Quaternion
    """Unit quaternion (x, y, z, w) rotating ``child`` axes into ``parent``."""

    @field_validator("orientation_xyzw")
    @classmethod
    def _unit_quaternion(cls, q: tuple[float, ...]) -> tuple[float, ...]:
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            raise ValueError(f"quaternion norm is {norm:.6g}; a unit quaternion (norm 1 within "
                             f"{QUATERNION_NORM_TOLERANCE}) is required")
        if abs(norm - 1.0) < 1e-12:
            return tuple(float(v) for v in q)  # already unit: keep the bits, so round trips are exact
        return tuple(float(v) / norm for v in q)

    @classmethod
    def from_matrix(cls, T: np.ndarray, parent: str, child: str) -> "Pose":
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"expected a finite 4x4 transform, got shape {T.shape}")
        quat = Rotation.from_matrix(T[:3, :3]).as_quat()  # (x, y, z, w)
        return cls(parent=parent, child=child, position_m=tuple(T[:3, 3]), orientation_xyzw=tuple(quat))

    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous transform T_parent_child."""
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(self.orientation_xyzw).as_matrix()
        T[:3, 3] = self.position_m
        return T


#: How far a plane's normal may stray from unit length before it is refused rather than normalized.
NORMAL_NORM_TOLERANCE = 1e-3


class Plane(Struct):
    """A plane in a named frame: the points p with normal . p + offset_m = 0; normal . p + offset_m
    is a point's height above it (the support an object stands on: normal up)."""

    frame: str = Field(min_length=1, max_length=64)
    """The frame of ``normal`` and ``offset_m``, e.g. ``base``."""
    normal: Vector3
    """Unit normal, pointing to the side the heights are positive on."""
    offset_m: Coordinate
    """Metres."""

    @field_validator("normal")
    @classmethod
    def _unit_normal(cls, n: tuple[float, ...]) -> tuple[float, ...]:
        norm = float(np.linalg.norm(n))
        if abs(norm - 1.0) > NORMAL_NORM_TOLERANCE:
            raise ValueError(f"normal has length {norm:.6g}; a unit vector (within {NORMAL_NORM_TOLERANCE}) is required")
        return tuple(float(v) / norm for v in n)


class PoseStamped(Message):
    """A pose at an instant, for publications such as the arm state."""

    schema_name = "hitl.PoseStamped"
    schema_version = 1

    stamp_s: float = Field(ge=0)
    """Seconds since the Unix epoch (or since the simulation started, for the simulated world)."""
    pose: Pose

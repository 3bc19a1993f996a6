"""What cameras produce: intrinsics, RGB-D frames, point clouds."""
from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import Field, model_validator

from schemas.arrays import Array
from schemas.base import Message, Struct
from schemas.geometry import FRAME_BASE, FRAME_CAMERA, Pose

#: Largest image side accepted (pixels); a 4K sensor fits, a corrupt header does not.
MAX_IMAGE_SIDE_PX = 8192

#: A frame id: key-like chunks joined by '/', e.g. ``hand/3f9a2c1d/000042`` (camera, driver run,
#: counter). It names one frame's pixels for as long as the ring that holds it keeps them.
FRAME_ID_PATTERN = r"^[A-Za-z0-9_\-]{1,64}(/[A-Za-z0-9_\-]{1,64}){0,3}$"
FrameId = Annotated[str, Field(pattern=FRAME_ID_PATTERN, max_length=200)]


class Intrinsics(Struct):
    """Pinhole intrinsics of the camera optical frame C (x right, y down, z forward)."""

    width_px: int = Field(gt=0, le=MAX_IMAGE_SIDE_PX)
    height_px: int = Field(gt=0, le=MAX_IMAGE_SIDE_PX)
    # [choice] bounds far beyond any lens, so that huge values are refused here, not overflowed later.
    fx_px: float = Field(gt=0, le=1e6)
    fy_px: float = Field(gt=0, le=1e6)
    cx_px: float = Field(ge=-1e6, le=1e6)
    cy_px: float = Field(ge=-1e6, le=1e6)

    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    @property
    def fovy_deg(self) -> float:
        """The vertical field of view (what a renderer such as MuJoCo's camera takes)."""
        return float(np.degrees(2 * np.arctan2(self.height_px / 2, self.fy_px)))


class RGBDFrame(Message):
    """One registered colour + depth image with its intrinsics and where the camera was."""

    schema_name = "hitl.RGBDFrame"
    schema_version = 3   # 2: frame_id; 3: source, and stamp_s on the wall clock

    frame_id: FrameId
    """Unique per frame, assigned by the camera driver; later requests may name the frame by it
    instead of carrying its pixels (see ``FrameOrId``)."""
    camera: str = Field(min_length=1, max_length=64)
    """Which camera, e.g. ``hand``."""
    source: str = Field(pattern=r"^[A-Za-z0-9_\-]{1,64}$")
    """Who captured it: the principal of the camera driver (``camera``; the simulated world serves
    the camera under that name). A consumer refuses frames from a source it does not expect."""
    stamp_s: float = Field(ge=0)
    """Capture time, seconds since the Unix epoch on the capturing machine's clock (NTP): a consumer
    refuses a frame older than its ``max_age_s`` (``services/common/frames.py``)."""
    intrinsics: Intrinsics
    color_rgb: Array(np.uint8, (None, None, 3))
    """(H, W, 3) 8-bit RGB, registered to the depth image."""
    depth_m: Array(np.float32, (None, None))
    """(H, W) depth along the optical axis in metres; 0 where the sensor has no reading."""
    T_base_cam: Pose
    """The camera optical frame in the base frame at capture time."""

    @model_validator(mode="after")
    def _consistent(self) -> "RGBDFrame":
        h, w = self.intrinsics.height_px, self.intrinsics.width_px
        if self.color_rgb.shape[:2] != (h, w) or self.depth_m.shape != (h, w):
            raise ValueError(f"image sizes {self.color_rgb.shape[:2]} (color) and {self.depth_m.shape} (depth) "
                             f"must both equal the intrinsics' (height, width) = ({h}, {w})")
        if (self.depth_m < 0).any():
            raise ValueError("depth_m must be >= 0 (0 marks a missing reading)")
        if (self.T_base_cam.parent, self.T_base_cam.child) != (FRAME_BASE, FRAME_CAMERA):
            raise ValueError(f"T_base_cam must go from {FRAME_BASE!r} to {FRAME_CAMERA!r}, got "
                             f"{self.T_base_cam.parent!r} -> {self.T_base_cam.child!r}")
        return self


#: A request's frame: the frame itself, or the id of one the camera (or the vision service) holds
#: in its ring of recent frames. An unknown or expired id is answered ``not_found``.
FrameOrId = RGBDFrame | FrameId


class PointCloud(Message):
    """Points in a named frame, optionally with colours and normals."""

    schema_name = "hitl.PointCloud"
    schema_version = 1

    frame: str = Field(min_length=1, max_length=64)
    """The frame the points are expressed in, e.g. ``base``."""
    points_m: Array(np.float32, (None, 3))
    """(N, 3) xyz in metres."""
    colors_rgb: Array(np.uint8, (None, 3)) | None = None
    """(N, 3) 8-bit RGB per point, or absent."""
    normals: Array(np.float32, (None, 3)) | None = None
    """(N, 3) unit normals per point, or absent."""

    @model_validator(mode="after")
    def _same_length(self) -> "PointCloud":
        n = len(self.points_m)
        for name in ("colors_rgb", "normals"):
            extra = getattr(self, name)
            if extra is not None and len(extra) != n:
                raise ValueError(f"{name} has {len(extra)} rows but points_m has {n}")
        return self

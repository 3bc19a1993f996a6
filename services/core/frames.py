"""The RGB-D frame every vision and detection module works on, whatever its source.

A source is the simulated world or a real camera (over the ``camera/<cam>/capture`` key), or a
recording on disk (``services/vision/replay.py``). Algorithm modules take :class:`RGBD` and plain
numpy arrays; they know nothing of Zenoh or msgpack.
"""
from __future__ import annotations

import uuid
from dataclasses import dataclass, field

import numpy as np

from schemas.geometry import FRAME_BASE, FRAME_CAMERA, Pose
from schemas.sensing import Intrinsics, RGBDFrame


@dataclass(frozen=True)
class RGBD:
    """One registered colour + depth image.

    ``depth_m`` is the z-depth along the optical axis (camera frame C: x right, y down, z forward),
    0 where the sensor has no reading. ``T_base_cam`` places C in the base frame B, or is None for
    a recording without camera poses (results then stay in C).
    """

    color_rgb: np.ndarray          # (H, W, 3) uint8
    depth_m: np.ndarray            # (H, W) float32
    intrinsics: Intrinsics
    T_base_cam: np.ndarray | None  # (4, 4) or None
    stamp_s: float = 0.0
    """Capture time, Unix epoch seconds (wall clock), as on the wire."""
    camera: str = "hand"
    source: str = "unknown"
    """Who captured it (``schemas.sensing.RGBDFrame.source``); a driver sets its principal."""
    frame_id: str = field(default_factory=lambda: new_frame_id("local"))
    """Names this frame's pixels (caches key on it); a camera driver assigns ``<camera>/<run>/<n>``."""

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth_m.shape

    def points_cam(self, mask: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) points in C of the valid depth pixels (inside ``mask`` when given), row-major order."""
        valid = self.depth_m > 0
        if mask is not None:
            valid &= mask.astype(bool)
        rows, cols = np.nonzero(valid)
        z = self.depth_m[rows, cols].astype(np.float64)
        k = self.intrinsics
        return np.column_stack(((cols - k.cx_px) * z / k.fx_px, (rows - k.cy_px) * z / k.fy_px, z))

    def points_base(self, mask: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) points in B; needs ``T_base_cam``."""
        if self.T_base_cam is None:
            raise ValueError("this frame has no camera pose (T_base_cam); its points exist only in the camera frame")
        p = self.points_cam(mask)
        return p @ self.T_base_cam[:3, :3].T + self.T_base_cam[:3, 3]

    def deproject(self, u_px: float, v_px: float, depth_m: float) -> np.ndarray:
        """The point in C seen at pixel (u = column, v = row) at ``depth_m``."""
        k = self.intrinsics
        return np.array([(u_px - k.cx_px) * depth_m / k.fx_px, (v_px - k.cy_px) * depth_m / k.fy_px, depth_m])

    @classmethod
    def from_message(cls, frame: RGBDFrame) -> "RGBD":
        return cls(color_rgb=frame.color_rgb, depth_m=frame.depth_m, intrinsics=frame.intrinsics,
                   T_base_cam=frame.T_base_cam.matrix(), stamp_s=frame.stamp_s, camera=frame.camera,
                   source=frame.source, frame_id=frame.frame_id)

    def to_message(self) -> RGBDFrame:
        if self.T_base_cam is None:
            raise ValueError("a frame on the wire carries its camera pose; this one has none")
        return RGBDFrame(frame_id=self.frame_id, camera=self.camera, source=self.source, stamp_s=self.stamp_s, intrinsics=self.intrinsics,
                         color_rgb=self.color_rgb, depth_m=self.depth_m,
                         T_base_cam=Pose.from_matrix(self.T_base_cam, FRAME_BASE, FRAME_CAMERA))


def new_frame_id(prefix: str) -> str:
    """A frame id no other frame has: ``<prefix>/<random run id>`` (drivers append a counter)."""
    return f"{prefix}/{uuid.uuid4().hex[:16]}"


def project_to_image(intrinsics: Intrinsics, T_base_cam: np.ndarray, points_base: np.ndarray) -> np.ndarray:
    """(N, 3) points in B -> (N, 3) of (u, v, z): the pixel (u = column, v = row) at which a camera at
    ``T_base_cam`` sees each point, and its depth z along the optical axis (z <= 0: behind the camera)."""
    points = np.asarray(points_base, dtype=np.float64).reshape(-1, 3)
    T_cam_base = np.linalg.inv(T_base_cam)
    p = points @ T_cam_base[:3, :3].T + T_cam_base[:3, 3]
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intrinsics.fx_px * p[:, 0] / z + intrinsics.cx_px
        v = intrinsics.fy_px * p[:, 1] / z + intrinsics.cy_px
    return np.column_stack((u, v, z))

"""The grasp-detector interface of dissertation sec. 5.1, shared by every backend.

A detector takes one RGB-D frame and the pixel the user selected and returns 7-DoF grasps (a 6-DoF
pose of the gripper frame G plus the opening width) near that pixel, each with a score in [0, 1].
The model-free default is :class:`services.detect.antipodal.AntipodalDetector`; a learned
Contact-GraspNet-like detector on the GPU box implements the same :class:`GraspDetector`.

"No grasp" is an empty list, never an error: the dissertation's detector finds none for objects
too thin to separate from the table (sec. 2.2, sec. 8.3.2 group 1), and the orchestrator then takes the
silhouette path. Bad input (a pixel outside the image, no depth at it, non-finite values) raises
:class:`DetectInputError`, the one error type of this module.

Frames (DESIGN.md): camera optical frame C (x right, y down, z forward); gripper frame G
(z approach, x closing direction, y along the finger width). Grasp poses are ``T_cam_gripper``:
G expressed in C. Units are SI.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from schemas.geometry import FRAME_CAMERA
from services.core.frames import RGBD

#: Side (pixels) of the window around the selected pixel that must hold at least one depth reading.
#: [choice] Real D435 frames and the simulated sensor leave holes a few pixels wide at depth edges
#: and on dark surfaces; a click on such a hole still means the surface around it.
DEPTH_PROBE_SIDE_PX = 9

#: How far a rotation may stray from orthonormal before a camera pose is refused [choice: float32 round-off].
ROTATION_TOLERANCE = 1e-4


class DetectInputError(ValueError):
    """A detection request that cannot be served as given; the message says which input and why."""


@dataclass(frozen=True)
class GraspCandidate:
    """One detected grasp, in the camera frame C of the frame it was detected on."""

    T_cam_gripper: np.ndarray
    """(4, 4) pose of the gripper frame G in C at the grasp (fingertips around the object)."""
    width_m: float
    """Opening to command before closing: the contact width plus a clearance per finger, <= the stroke."""
    contact_width_m: float
    """Distance between the two contacts along the closing axis x_G (what the fingers close to)."""
    score: float
    """Quality in [0, 1], as the producing detector defines it (see its docstring)."""
    contacts_cam: np.ndarray
    """(2, 3) the contact points in C (finger at -x_G first)."""
    terms: dict[str, float] = field(default_factory=dict)
    """The factors the score is made of, by name, each in [0, 1] (for logs and the GUI)."""
    frame: str = FRAME_CAMERA
    """Name of the frame the pose is expressed in."""

    @property
    def approach_cam(self) -> np.ndarray:
        """Unit approach direction z_G in C."""
        return self.T_cam_gripper[:3, 2]


class GraspDetector(ABC):
    """What every grasp detector offers. ``detect`` validates the request once for all backends,
    then calls the backend's ``_detect`` with a checked, integer pixel."""

    name: ClassVar[str] = "abstract"

    def detect(self, frame: RGBD, selected_px: tuple[float, float], *,
               scene_points_cam: np.ndarray | None = None) -> list[GraspCandidate]:
        """Grasps near ``selected_px`` = (u, v) = (column, row), best first; [] for "no grasp".

        ``scene_points_cam``: an optional scene cloud (N, 3) in this frame's C (e.g. a two-view
        fusion, sec. 4.3) to detect and check collisions on instead of the frame's own depth.
        Raises :class:`DetectInputError` for input that cannot be served.
        """
        px = check_request(frame, selected_px, scene_points_cam)
        return self._detect(frame, px, scene_points_cam)

    @abstractmethod
    def _detect(self, frame: RGBD, selected_px: tuple[int, int],
                scene_points_cam: np.ndarray | None) -> list[GraspCandidate]:
        """The backend's work on a validated request."""


def check_request(frame: RGBD, selected_px: tuple[float, float],
                  scene_points_cam: np.ndarray | None = None) -> tuple[int, int]:
    """The selected pixel as integers (u, v) if the request can be served, else DetectInputError."""
    if not isinstance(frame, RGBD):
        raise DetectInputError(f"frame must be a services.core.frames.RGBD, got {type(frame).__name__}")
    depth = np.asarray(frame.depth_m)
    k = frame.intrinsics
    if depth.ndim != 2 or depth.shape != (k.height_px, k.width_px):
        raise DetectInputError(f"depth_m has shape {depth.shape}; the intrinsics say (height, width) = "
                               f"({k.height_px}, {k.width_px})")
    if np.asarray(frame.color_rgb).shape[:2] != depth.shape:
        raise DetectInputError(f"color_rgb has shape {np.asarray(frame.color_rgb).shape}, "
                               f"depth_m {depth.shape}: the images must be registered")
    bad = ~np.isfinite(depth)
    if bad.any():
        raise DetectInputError(f"depth_m has {int(bad.sum())} non-finite values; mark missing readings with 0")
    if (depth < 0).any():
        raise DetectInputError("depth_m has negative values; depth is >= 0 (0 = no reading)")
    if frame.T_base_cam is not None:
        T = np.asarray(frame.T_base_cam, dtype=np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise DetectInputError(f"T_base_cam must be a finite 4x4 matrix, got shape {T.shape}")
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=ROTATION_TOLERANCE) or np.linalg.det(R) < 0 \
                or not np.allclose(T[3], (0, 0, 0, 1)):
            raise DetectInputError("T_base_cam is not a rigid transform")
    if scene_points_cam is not None:
        p = np.asarray(scene_points_cam)
        if p.ndim != 2 or p.shape[1] != 3 or not np.issubdtype(p.dtype, np.number):
            raise DetectInputError(f"scene_points_cam must be an (N, 3) array of numbers, got shape {p.shape}")
        if not np.isfinite(p).all():
            raise DetectInputError("scene_points_cam has non-finite values")

    try:
        u, v = (float(c) for c in selected_px)
    except (TypeError, ValueError):
        raise DetectInputError(f"selected_px must be two numbers (u, v), got {selected_px!r}") from None
    if not (np.isfinite(u) and np.isfinite(v)):
        raise DetectInputError(f"selected_px must be finite, got ({u}, {v})")
    h, w = depth.shape
    if not (0 <= u < w and 0 <= v < h):
        raise DetectInputError(f"selected pixel (u={u:g}, v={v:g}) is outside the {w} x {h} image "
                               f"(u in [0, {w}), v in [0, {h}))")
    ui, vi = int(u), int(v)
    if not (probe_window(depth, (ui, vi), DEPTH_PROBE_SIDE_PX) > 0).any():
        raise DetectInputError(f"no depth reading within {DEPTH_PROBE_SIDE_PX // 2} px of the selected pixel "
                               f"(u={ui}, v={vi}): the sensor saw nothing there")
    return ui, vi


def probe_window(image: np.ndarray, center_px: tuple[int, int], side_px: int) -> np.ndarray:
    """The square ``side_px`` window of ``image`` centred on (u, v), clipped to the image."""
    return image[square_slices(image.shape[:2], center_px, side_px)]


def square_slices(shape: tuple[int, int], center_px: tuple[int, int], side_px: int) -> tuple[slice, slice]:
    """(rows, cols) slices of the square of ``side_px`` centred on (u, v), clipped to the image."""
    u, v = center_px
    half = side_px // 2
    h, w = shape
    return slice(max(0, v - half), min(h, v + half + 1)), slice(max(0, u - half), min(w, u + half + 1))


def square_mask(shape: tuple[int, int], center_px: tuple[int, int], side_px: int) -> np.ndarray:
    """The small square mask of sec. 5.1 centred at the selected pixel: (H, W) bool."""
    mask = np.zeros(shape, dtype=bool)
    mask[square_slices(shape, center_px, side_px)] = True
    return mask


def mask_side_px(frame: RGBD, selected_px: tuple[int, int], side_m: float) -> int:
    """Side in pixels of a square that spans ``side_m`` on the surface at the selected pixel (its
    median depth in the probe window), so that the mask covers the same part of an object whatever
    the camera distance. At least 3 px."""
    window = probe_window(frame.depth_m, selected_px, DEPTH_PROBE_SIDE_PX)
    depth_m = float(np.median(window[window > 0]))
    k = frame.intrinsics
    side = int(round(side_m * 0.5 * (k.fx_px + k.fy_px) / depth_m))
    return max(3, side | 1)  # odd, so the square is centred on the pixel

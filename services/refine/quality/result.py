"""The result of scoring N poses on one silhouette."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LEFT, RIGHT = 0, 1
"""Side index: LEFT is the finger at dr = -r/2 (it closes towards {G} +x), RIGHT the one at +r/2."""


@dataclass
class QualityBatch:
    """Scores, features and everything needed to draw them, for N poses.

    Frames (see projection.py): image x = column, y = row, pixels; {G} is the projected-gripper
    frame of each pose, x = closing direction (cos theta, sin theta), y = along the finger width.
    n = n_lines; line i (0-based) lies at {G} y = line_offset_px[i]. Side 0 = LEFT, 1 = RIGHT.
    Per-line entries are NaN / False where they do not exist: no grasp point on that line and
    side; everything for a colliding pose (the search stops, sec. 3.2.1); contacts, normals and
    features for a missing pose.
    """

    poses: np.ndarray
    """(N, 3) float64 (x_px, y_px, theta_rad) as evaluated."""
    score: np.ndarray
    """(N,) float64 in [0, 1], eq. (3.21); 0 where ``collision`` or ``missing``."""
    collision: np.ndarray
    """(N,) bool, I_c: an object pixel lies under a finger: at a grasp line's end (sec. 3.2.1) or
    within the finger's thickness beyond it (``finger_thickness_px``, swept along each line)."""
    missing: np.ndarray
    """(N,) bool, I_m: a side has no grasp point on any line (and no collision) (sec. 3.2.1)."""
    features: np.ndarray
    """(N, 4) float64 (D_t [ratio to r/2], R_r [deg], S_a [deg], S_f [px]), eqs. (3.14)-(3.20);
    NaN where ``collision`` or ``missing``."""
    feature_scores: np.ndarray
    """(N, 4) float64 in [0, 1]: the normalized features of sec. 3.3; NaN like ``features``."""
    grasp_distance_px: np.ndarray
    """(N, 2, n) float64, the GRPV of eq. (3.4): {G} x of each line's outermost grasp point."""
    grasp_point_px: np.ndarray
    """(N, 2, n, 2) float64 image (x, y) of those grasp points (the float32 points the search read,
    before rounding to a pixel)."""
    contact: np.ndarray
    """(N, 2, n) bool: the grasp point is a primary or secondary contact (sec. 3.2.1)."""
    normal: np.ndarray
    """(N, 2, n, 2) float64 unit contact normals (CPN of eq. 3.7) in image (x, y) axes, eq. (3.8)."""
    contact_angle_deg: np.ndarray
    """(N, 2, n) float64 beta of eq. (3.16) at each contact, in [-90, 90] degrees."""
    translation_px: np.ndarray
    """(N,) float64 {G} x of the midpoint of the two primary contacts (T_d of Fig. 3.10, signed):
    moving the pose centre this far along its closing direction centres it on them."""
    rotation_direction: np.ndarray
    """(N,) int8 sense of the torque the primary contacts put on the object about {G} z: +1 turns
    it from {G} +x towards +y (the sense of increasing theta), -1 the other way, 0 none."""
    line_offset_px: np.ndarray
    """(n,) float64 dw_i of eq. (3.3); a contact's center offset (CPD of eq. 3.7) is its line's."""
    open_width_px: float
    """r."""
    finger_width_px: float
    """w."""
    finger_thickness_px: float = 0.0
    """t: each finger's thickness along {G} x, swept for the collision indicator."""

    @property
    def n_lines(self) -> int:
        return len(self.line_offset_px)

    def __len__(self) -> int:
        return len(self.score)

    @classmethod
    def allocate(
        cls, poses: np.ndarray, line_offset_px: np.ndarray, open_width_px: float, finger_width_px: float,
        finger_thickness_px: float = 0.0,
    ) -> "QualityBatch":
        """A batch for ``poses`` with every entry 'absent' (NaN / False / -1), to be filled in."""
        n_poses, n_lines = len(poses), len(line_offset_px)

        def nans(*shape):  # np.empty + fill: np.full's Python layer costs more than the fill here
            a = np.empty(shape)
            a.fill(np.nan)
            return a

        return cls(
            poses=poses,
            score=np.zeros(n_poses),
            collision=np.zeros(n_poses, bool),
            missing=np.zeros(n_poses, bool),
            features=nans(n_poses, 4),
            feature_scores=nans(n_poses, 4),
            grasp_distance_px=nans(n_poses, 2, n_lines),
            grasp_point_px=nans(n_poses, 2, n_lines, 2),
            contact=np.zeros((n_poses, 2, n_lines), bool),
            normal=nans(n_poses, 2, n_lines, 2),
            contact_angle_deg=nans(n_poses, 2, n_lines),
            translation_px=nans(n_poses),
            rotation_direction=np.zeros(n_poses, np.int8),
            line_offset_px=line_offset_px,
            open_width_px=open_width_px,
            finger_width_px=finger_width_px,
            finger_thickness_px=finger_thickness_px,
        )

"""The grasp quality query ``refine/quality`` (dissertation chapter 3).

Scores N planar grasp poses on one object silhouette with the object-movement quality measure.
Pixel coordinates: x = image column, y = image row; theta is the angle of the closing direction
from the image +x axis towards +y (``services.refine.quality``).
"""
from __future__ import annotations

import numpy as np
from pydantic import Field

from schemas.arrays import Array
from schemas.base import Message

#: Most poses one request may score (about 0.1 to 1 s of work); larger sets are split by the caller.
MAX_POSES_PER_REQUEST = 200_000


class QualityRequest(Message):
    schema_name = "hitl.QualityRequest"
    schema_version = 1

    silhouette: Array(np.uint8, (None, None))
    """(H, W) binary object mask: 0 = background, one nonzero value (1 or 255) = object."""
    poses_px: Array(np.float64, (None, 3))
    """(N, 3) poses (x_px, y_px, theta_rad); centres inside the image."""
    open_width_px: float = Field(gt=1)
    """r: the open gripper's width projected into the image (> 1 px: a grasp line needs a point)."""
    finger_width_px: float = Field(gt=0)
    """w: the finger width projected into the image."""
    n_lines: int = Field(ge=1)
    """n: grasp lines per finger, in [1, w]."""
    with_lines: bool = False
    """Also return the per-line grasp points, contacts and normals (what drawing needs)."""


class QualityReply(Message):
    """Per pose: the score of eq. (3.21), the indicators and the features of sec. 3.2.2.

    Feature arrays hold NaN where a pose collides or misses (no contact, nothing to measure).
    """

    schema_name = "hitl.QualityReply"
    schema_version = 1

    score: Array(np.float64, (None,))
    """(N,) in [0, 1]; 0 where ``collision`` or ``missing``."""
    collision: Array(np.bool_, (None,))
    """(N,) I_c: a finger end point lies on the object."""
    missing: Array(np.bool_, (None,))
    """(N,) I_m: a finger touches nothing on any line."""
    features: Array(np.float64, (None, 4), finite=False)
    """(N, 4) (D_t as a ratio of r/2, R_r deg, S_a deg, S_f px); NaN where not measurable."""
    feature_scores: Array(np.float64, (None, 4), finite=False)
    """(N, 4) the normalized feature scores of sec. 3.3 in [0, 1]; NaN where not measurable."""
    translation_px: Array(np.float64, (None,), finite=False)
    """(N,) signed offset along the closing direction from the pose centre to the midpoint of the
    primary contacts; NaN where not measurable."""
    line_offset_px: Array(np.float64, (None,))
    """(n,) offset of each grasp line along the finger width (eq. 3.3)."""
    grasp_point_px: Array(np.float64, (None, 2, None, 2), finite=False) | None = None
    """(N, 2, n, 2) image (x, y) of each side's (left, right) outermost grasp point per line; NaN
    where none. Only with ``with_lines``."""
    contact: Array(np.bool_, (None, 2, None)) | None = None
    """(N, 2, n) the grasp point is a primary or secondary contact. Only with ``with_lines``."""
    normal: Array(np.float64, (None, 2, None, 2), finite=False) | None = None
    """(N, 2, n, 2) unit contact normals in image (x, y); NaN where none. Only with ``with_lines``."""

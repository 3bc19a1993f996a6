"""Every constant of the object-movement grasp quality measure (dissertation chapter 3).

Each value names the equation or section it comes from. Where chapter 3 gives no number, the
value is marked [choice] and the comment says why it was chosen. The values set by experiment,
which an operator may tune, are the fields of :class:`QualityParams` (the refine service's
``[refinement.quality]`` settings); the rest are module constants.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# --- 3.2.1 contact normals: the m x m weighted neighbour window, eqs (3.8)-(3.13) -----------------
NORMAL_WINDOW_SIZE = 7
"""m of eq. (3.8): 3, 5, 7 and 9 were tried; 7 gave the best normals (sec. 3.2.1)."""

NORMAL_WINDOW_WEIGHTS = np.array(
    [
        [0.000, 0.314, 0.813, 1.000, 0.813, 0.314, 0.000],
        [0.314, 1.000, 1.000, 1.000, 1.000, 1.000, 0.314],
        [0.813, 1.000, 1.000, 1.000, 1.000, 1.000, 0.813],
        [1.000, 1.000, 1.000, 1.000, 1.000, 1.000, 1.000],
        [0.813, 1.000, 1.000, 1.000, 1.000, 1.000, 0.813],
        [0.314, 1.000, 1.000, 1.000, 1.000, 1.000, 0.314],
        [0.000, 0.314, 0.813, 1.000, 0.813, 0.314, 0.000],
    ]
)
"""M_w of eq. (3.13): weights that round the square window into a circle."""

NORMAL_WEIGHT_SCALE = 1000
"""The window sums are taken with M_w * 1000 (integers). The normal of eq. (3.8) is normalized, so
the scale does not change it, and integer sums are exact in any summation order: the batch and the
reference paths get the same normal to the bit, and a symmetric window gives exactly zero."""

# --- 3.2.2 high-level features ----------------------------------------------------------------------
CONTACT_ANGLE_LIMIT_DEG = 90.0
"""|beta| of eq. (3.16) lies in [0, 90] degrees (sec. 3.2.2). A window normal that points away from
the finger (possible at one-pixel spikes) is clipped to 90 degrees."""

SLIPPAGE_INDICATOR_ZERO_TOL_DEG = 1e-9
"""SI^e of eq. (3.17) is 'zero' below this: float summation noise, not a polarity change."""

NO_AFTER_ROTATION_CONTACT_DEG = 90.0
"""[choice] R_r when there is torque but neither side has a grasp point in its potential
after-rotation contact region (eq. 3.15 takes the minimum of an empty set): nothing stops the
rotation inside the gripper, the worst case. It scores 0 like anything above 60 degrees."""

# --- 3.3 scoring ------------------------------------------------------------------------------------
FORCE_PLACEMENT_KNOTS_W = (0.0, 0.25, 0.5)
"""S_f knots as fractions of the finger width w: scores 1 at 0, 0.75 at w/4, 0 at w/2 (sec. 3.3)."""

FORCE_PLACEMENT_KNOT_SCORES = (1.0, 0.75, 0.0)
"""The scores at FORCE_PLACEMENT_KNOTS_W (sec. 3.3)."""

# --- input limits -------------------------------------------------------------------------------------
MAX_IMAGE_SIDE_PX = 32_766
"""[choice] silhouettes larger than this a side are refused: the batch path samples the mask with
OpenCV's remap, which holds pixel coordinates in 16-bit integers (below 2**15 - 1)."""

MAX_WIDTH_PX = 10_000.0
"""[choice] open and finger widths above this are refused: more than twice a 4K image's diagonal,
so no real projection, while the work per pose grows with the width."""


# --- the values an operator may tune (settings of the refine service) -----------------------------


@dataclass(frozen=True)
class QualityParams:
    """The quality measure's tunable values; ``[refinement.quality]`` in the refine service's
    settings, used by ``refine/quality`` and by the refinement's Algorithm 6.2 alike."""

    secondary_contact_tol_px: float = 2.0
    """[choice] A grasp point is a secondary contact when its grasp distance is within this many
    pixels of the primary contact's on the same side (sec. 3.2.1 gives no number). Why 2 px: a
    straight edge parallel to the finger, sampled at the nearest pixel at any roll theta, gives grasp
    distances that differ by up to 1 px between lines, and a segmentation mask's boundary is
    uncertain by about 1 px more; both must still count as one flat contact. A larger value would
    count points the finger does not touch (at the bench's 120 px for the 2F-85's 85 mm stroke, 2 px
    is 1.4 mm)."""
    translation_zero_score: float = 1.0
    """tau of D_t: D_t is a ratio to r/2, so a translation of half the opening scores 0 (sec. 3.3)."""
    rotation_zero_score_deg: float = 60.0
    """tau of R_r, set by experiment (sec. 3.3)."""
    slippage_angle_zero_score_deg: float = 60.0
    """tau of S_a, set by experiment (sec. 3.3)."""
    min_score_weight: float = 0.9
    """k of eq. (3.21): the worst feature dominates (k >> 0.5), set by experiment (sec. 3.3)."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.secondary_contact_tol_px <= 20.0:
            raise ValueError(f"secondary_contact_tol_px must be in [0, 20] px, got {self.secondary_contact_tol_px}")
        for name, top in (("translation_zero_score", 10.0), ("rotation_zero_score_deg", 180.0),
                          ("slippage_angle_zero_score_deg", 90.0)):
            if not 0.0 < getattr(self, name) <= top:
                raise ValueError(f"{name} must be in (0, {top}], got {getattr(self, name)}")
        if not 0.0 <= self.min_score_weight <= 1.0:
            raise ValueError(f"min_score_weight must be in [0, 1], got {self.min_score_weight}")


DEFAULT_QUALITY = QualityParams()

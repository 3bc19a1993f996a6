"""Grasp quality scoring of sec. 3.3: per-feature linear normalization and eq. (3.21)."""
from __future__ import annotations

import numpy as np

from .params import DEFAULT_QUALITY, FORCE_PLACEMENT_KNOT_SCORES, FORCE_PLACEMENT_KNOTS_W, QualityParams

FEATURE_NAMES = ("D_t", "R_r_deg", "S_a_deg", "S_f_px")
"""Column order of ``features`` and ``feature_scores``."""


def feature_scores(features: np.ndarray, finger_width_px: float, params: QualityParams = DEFAULT_QUALITY) -> np.ndarray:
    """(..., 4) scores in [0, 1] of (D_t, R_r deg, S_a deg, S_f px): each a line through (0, 1) and
    (tau, 0), clamped; S_f through (0, 1), (w/4, 0.75), (w/2, 0) (sec. 3.3). Rows must be finite."""
    knots_px = np.asarray(FORCE_PLACEMENT_KNOTS_W) * finger_width_px
    scores = np.empty(features.shape)  # filled column by column (np.stack costs more than the work for one pose)
    scores[..., 0] = np.interp(features[..., 0], (0.0, params.translation_zero_score), (1.0, 0.0))
    scores[..., 1] = np.interp(features[..., 1], (0.0, params.rotation_zero_score_deg), (1.0, 0.0))
    scores[..., 2] = np.interp(features[..., 2], (0.0, params.slippage_angle_zero_score_deg), (1.0, 0.0))
    scores[..., 3] = np.interp(features[..., 3], knots_px, FORCE_PLACEMENT_KNOT_SCORES)
    return scores


def combined_score(scores: np.ndarray, params: QualityParams = DEFAULT_QUALITY) -> np.ndarray:
    """Eq. (3.21): S = k s_min + (1 - k) s_o, s_o the mean of the other three feature scores."""
    s_min = scores.min(axis=-1)
    s_others = (scores.sum(axis=-1) - s_min) / (scores.shape[-1] - 1)
    k = params.min_score_weight
    return k * s_min + (1 - k) * s_others

"""The object-movement grasp quality measure of the dissertation's chapter 3.

    from services.refine.quality import evaluate_batch
    result = evaluate_batch(silhouette, poses, open_width_px=120, finger_width_px=20, n_lines=10)
    result.score, result.features  # (N,), (N, 4) = (D_t, R_r deg, S_a deg, S_f px)

The fingers' thickness is swept for the collision indicator (keyword ``finger_thickness_px``;
default: the 2F-85's at the scale of the open width r). Where this departs from the text of
chapter 3, and why, is written in reference.py.

Pure numpy/OpenCV: no Zenoh here. ``evaluate_batch`` is the fast, vectorized path;
``evaluate_reference`` the readable one-pose-at-a-time path it is tested against.
"""
from .batch import evaluate_batch
from .inputs import QualityInputError, validate_inputs
from .params import DEFAULT_QUALITY, QualityParams
from .reference import evaluate_reference
from .result import LEFT, RIGHT, QualityBatch
from .scoring import FEATURE_NAMES

__all__ = [
    "DEFAULT_QUALITY",
    "FEATURE_NAMES",
    "LEFT",
    "RIGHT",
    "QualityBatch",
    "QualityInputError",
    "QualityParams",
    "evaluate_batch",
    "evaluate_reference",
    "validate_inputs",
]

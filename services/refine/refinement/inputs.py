"""The one place where the refinement's inputs are checked."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .params import MAX_COORDINATE_M, MIN_OBJECT_POINTS, ROTATION_TOLERANCE
from .silhouette import CameraMask


class RefinementInputError(ValueError):
    """Bad input to the refinement. ``field`` names the argument (e.g. ``object_points_base``)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


@dataclass(frozen=True)
class RefinementInputs:
    T_base_grasp: np.ndarray | None
    object_points_base: np.ndarray
    """(N, 3) float64, finite, N >= MIN_OBJECT_POINTS."""
    scene_points_base: np.ndarray
    """(M, 3) float64, finite, possibly empty."""
    silhouette: CameraMask | None
    dropped_non_finite: int
    """Rows of the clouds that held NaN or inf and were left out (depth holes)."""


def _real_array(field: str, value: object) -> np.ndarray:
    try:
        a = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nested lists
        raise RefinementInputError(field, f"must be an array, got {type(value).__name__}") from exc
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)) or a.dtype == np.bool_:
        raise RefinementInputError(field, f"must hold real numbers, got dtype {a.dtype}")
    return np.asarray(a, dtype=np.float64)


def check_pose(field: str, value: object) -> np.ndarray:
    """A 4x4 rigid transform with a finite, orthonormal, right-handed rotation within reach."""
    T = _real_array(field, value)
    if T.shape != (4, 4):
        raise RefinementInputError(field, f"must be a 4x4 matrix, got shape {T.shape}")
    if not np.isfinite(T).all():
        raise RefinementInputError(field, "must be finite")
    if not np.allclose(T[3], (0, 0, 0, 1), atol=ROTATION_TOLERANCE):
        raise RefinementInputError(field, f"last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    error = np.abs(R.T @ R - np.eye(3)).max()
    if error > ROTATION_TOLERANCE or np.linalg.det(R) < 0:
        raise RefinementInputError(field, f"rotation must be orthonormal with det +1 (R^T R - I up to {error:.2g})")
    if np.linalg.norm(T[:3, 3]) > MAX_COORDINATE_M:
        raise RefinementInputError(field, f"position {T[:3, 3].tolist()} is more than {MAX_COORDINATE_M} m from the base "
                                          "(metres in the base frame?)")
    return T


def check_points(field: str, value: object, min_points: int) -> tuple[np.ndarray, int]:
    """(N, 3) finite points in metres within reach; rows with NaN / inf are dropped (depth holes)
    and counted. Fewer than ``min_points`` left is an error."""
    P = _real_array(field, value)
    if P.size == 0 and min_points == 0:
        return np.zeros((0, 3)), 0
    if P.ndim != 2 or P.shape[1] != 3:
        raise RefinementInputError(field, f"must be an (N, 3) array, got shape {P.shape}")
    finite = np.isfinite(P).all(axis=1)
    dropped = int(len(P) - finite.sum())
    P = P[finite]
    if len(P) < min_points:
        detail = f" ({dropped} non-finite rows dropped)" if dropped else ""
        raise RefinementInputError(field, f"needs at least {min_points} finite points, got {len(P)}{detail}")
    if len(P) and np.abs(P).max() > MAX_COORDINATE_M:
        raise RefinementInputError(field, f"holds points more than {MAX_COORDINATE_M} m from the base "
                                          "(metres in the base frame?)")
    return P, dropped


def check_camera_mask(value: object) -> CameraMask:
    if not isinstance(value, CameraMask):
        raise RefinementInputError("silhouette", f"must be a CameraMask, got {type(value).__name__}")
    mask = np.asarray(value.mask)
    if mask.ndim != 2 or mask.size == 0 or not (mask.dtype == np.bool_ or np.issubdtype(mask.dtype, np.integer)):
        raise RefinementInputError("silhouette.mask", f"must be a non-empty (H, W) bool or integer array, "
                                                      f"got shape {mask.shape} dtype {mask.dtype}")
    if not mask.any():
        raise RefinementInputError("silhouette.mask", "has no object pixel")
    K = _real_array("silhouette.K", value.K)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0 or \
            not np.allclose(K[2], (0, 0, 1)):
        raise RefinementInputError("silhouette.K", "must be a finite 3x3 pinhole matrix with positive focal lengths")
    T = check_pose("silhouette.T_base_cam", value.T_base_cam)
    return CameraMask(mask, K, T)


def validate(T_base_grasp: object, object_points_base: object, scene_points_base: object,
             silhouette: object) -> RefinementInputs:
    """Check every input of ``refine_grasp``; raises :class:`RefinementInputError` naming the first bad one."""
    T = None if T_base_grasp is None else check_pose("T_base_grasp", T_base_grasp)
    obj, dropped_obj = check_points("object_points_base", object_points_base, MIN_OBJECT_POINTS)
    if scene_points_base is None:
        scene, dropped_scene = np.zeros((0, 3)), 0
    else:
        scene, dropped_scene = check_points("scene_points_base", scene_points_base, 0)
    mask = None if silhouette is None else check_camera_mask(silhouette)
    return RefinementInputs(T, obj, scene, mask, dropped_obj + dropped_scene)

"""The one place where the inputs of the quality measure are checked."""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

from .params import MAX_WIDTH_PX


class QualityInputError(ValueError):
    """Bad input to the quality measure. ``field`` names the argument, ``value`` is what was given
    (for arrays: a short description or the first offending entry)."""

    def __init__(self, field: str, value: object, message: str) -> None:
        super().__init__(f"{field}: {message} (got {value})")
        self.field = field
        self.value = value


@dataclass(frozen=True)
class QualityInputs:
    """Inputs after validation.

    silhouette: (H, W) bool, True = object; pixel (row, col) covers x = col, y = row.
    poses: (N, 3) float64 (x_px, y_px, theta_rad), every centre inside the image.
    open_width_px: r; finger_width_px: w; n_lines: n (1 <= n <= w).
    """

    silhouette: np.ndarray
    poses: np.ndarray
    open_width_px: float
    finger_width_px: float
    n_lines: int


def _describe(a: np.ndarray) -> str:
    return f"array of shape {a.shape} and dtype {a.dtype}"


def _width(field: str, value: object, above_px: float, why: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise QualityInputError(field, repr(value), "must be a real number of pixels")
    width = float(value)
    if not math.isfinite(width) or width <= above_px:
        raise QualityInputError(field, repr(value), f"must be a finite number of pixels > {above_px:g}{why}")
    if width > MAX_WIDTH_PX:
        raise QualityInputError(field, repr(value), f"must be at most {MAX_WIDTH_PX:g} px")
    return width


def validate_inputs(
    silhouette: object, poses: object, open_width_px: object, finger_width_px: object, n_lines: object
) -> QualityInputs:
    """Check every input of :func:`evaluate_batch` and return them normalized.

    Raises :class:`QualityInputError` naming the first bad field: a silhouette that is not a 2-D
    bool or uint8 array, is empty or has no object pixel, or is not binary (uint8 must hold only
    0 and one other value: 0/1 or 0/255 masks); poses that are not an (N, 3) real array, hold a
    non-finite value or put a centre outside the image (x in [0, W - 1], y in [0, H - 1]); widths
    that are not finite numbers > 0 (the open width > 1 px) or exceed MAX_WIDTH_PX; n_lines that
    is not an integer in [1, finger_width_px]. ``field`` is the argument's name, or for one pose
    entry ``poses[k, column]``.
    """
    if not isinstance(silhouette, np.ndarray):
        raise QualityInputError("silhouette", type(silhouette).__name__, "must be a numpy array")
    if silhouette.ndim != 2 or silhouette.dtype not in (np.bool_, np.uint8):
        raise QualityInputError("silhouette", _describe(silhouette), "must be an (H, W) bool or uint8 array")
    if silhouette.size == 0:
        raise QualityInputError("silhouette", _describe(silhouette), "is empty")
    if silhouette.dtype == np.uint8:
        on_value = int(silhouette.max())
        if on_value == 0:
            raise QualityInputError("silhouette", "no nonzero pixel", "is empty: it has no object pixel")
        stray = np.flatnonzero((silhouette != 0) & (silhouette != on_value))
        if stray.size:
            row, col = divmod(int(stray[0]), silhouette.shape[1])
            raise QualityInputError(
                "silhouette",
                f"value {int(silhouette[row, col])} at row {row}, col {col} beside 0 and {on_value}",
                "must be binary (0 and one object value)",
            )
        mask = silhouette != 0
    else:
        mask = silhouette
        if not mask.any():
            raise QualityInputError("silhouette", "no True pixel", "is empty: it has no object pixel")
    height, width = mask.shape

    try:
        given = np.asarray(poses)
    except (TypeError, ValueError) as exc:  # ragged nested lists
        raise QualityInputError("poses", type(poses).__name__, "must be an (N, 3) array") from exc
    real = np.issubdtype(given.dtype, np.integer) or np.issubdtype(given.dtype, np.floating)
    if given.ndim != 2 or given.shape[1] != 3 or not real:
        raise QualityInputError("poses", _describe(given), "must be an (N, 3) real array of (x_px, y_px, theta_rad)")
    poses = given.astype(np.float64)
    bad = ~np.isfinite(poses)
    if bad.any():
        k, col = np.argwhere(bad)[0]
        raise QualityInputError(f"poses[{k}, {col}]", repr(float(poses[k, col])), "must be finite")
    for col, name, size in ((0, "x_px", width), (1, "y_px", height)):
        outside = (poses[:, col] < 0) | (poses[:, col] > size - 1)
        if outside.any():
            k = int(np.flatnonzero(outside)[0])
            raise QualityInputError(
                f"poses[{k}, {col}]",
                repr(float(poses[k, col])),
                f"{name} must lie in [0, {size - 1}] (inside the image)",
            )

    r = _width("open_width_px", open_width_px, 1.0, " (a grasp line needs a point between the fingers)")
    w = _width("finger_width_px", finger_width_px, 0.0, "")
    if isinstance(n_lines, bool) or not isinstance(n_lines, numbers.Integral):
        raise QualityInputError("n_lines", repr(n_lines), "must be an integer")
    n = int(n_lines)
    if not 1 <= n <= w:
        raise QualityInputError("n_lines", repr(n_lines), f"must lie in [1, finger_width_px = {w:g}]")
    return QualityInputs(silhouette=mask, poses=poses, open_width_px=r, finger_width_px=w, n_lines=n)

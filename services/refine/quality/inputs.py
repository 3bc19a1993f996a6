"""The one place where the inputs of the quality measure are checked."""
from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass

import cv2
import numpy as np

from .params import MAX_IMAGE_SIDE_PX, MAX_WIDTH_PX
from .projection import default_finger_thickness_px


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

    image: (H, W) uint8, C-contiguous, 0 = background, nonzero = object: the caller's mask itself
        (a bool mask viewed as uint8), never copied, so that a call costs what its poses read.
    poses: (N, 3) float64 (x_px, y_px, theta_rad), every centre inside the image.
    open_width_px: r; finger_width_px: w; n_lines: n (1 <= n <= w).
    finger_thickness_px: t, each finger's thickness along the closing direction (>= 0).
    """

    image: np.ndarray
    poses: np.ndarray
    open_width_px: float
    finger_width_px: float
    n_lines: int
    finger_thickness_px: float

    @functools.cached_property
    def silhouette(self) -> np.ndarray:
        """(H, W) bool, True = object; pixel (row, col) covers x = col, y = row (a whole-image pass,
        made only when asked: the reference and the drawings use it, the batch path does not)."""
        return self.image != 0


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
    silhouette: object, poses: object, open_width_px: object, finger_width_px: object, n_lines: object,
    finger_thickness_px: object = None,
) -> QualityInputs:
    """Check every input of :func:`evaluate_batch` and return them normalized.

    Raises :class:`QualityInputError` naming the first bad field: a silhouette that is not a 2-D
    bool or uint8 array, is empty or has no object pixel, or is not binary (uint8 must hold only
    0 and one other value: 0/1 or 0/255 masks); poses that are not an (N, 3) real array, hold a
    non-finite value or put a centre outside the image (x in [0, W - 1], y in [0, H - 1]); widths
    that are not finite numbers > 0 (the open width > 1 px) or exceed MAX_WIDTH_PX; n_lines that
    is not an integer in [1, finger_width_px]; a finger thickness that is not a finite number of
    pixels in [0, MAX_WIDTH_PX] (None: the gripper's, at the scale of r). ``field`` is the
    argument's name, or for one pose entry ``poses[k, column]``.

    Cheap on big images: no conversion or copy of the mask; one pass over it in C (a uint8 mask's
    binary check, about 25 us at 800 x 1280 here; a bool mask's search for an object pixel stops
    at the first).
    """
    if not isinstance(silhouette, np.ndarray):
        raise QualityInputError("silhouette", type(silhouette).__name__, "must be a numpy array")
    if silhouette.ndim != 2 or silhouette.dtype not in (np.bool_, np.uint8):
        raise QualityInputError("silhouette", _describe(silhouette), "must be an (H, W) bool or uint8 array")
    if silhouette.size == 0:
        raise QualityInputError("silhouette", _describe(silhouette), "is empty")
    if max(silhouette.shape) > MAX_IMAGE_SIDE_PX:
        raise QualityInputError("silhouette", _describe(silhouette), f"must be at most {MAX_IMAGE_SIDE_PX} px a side")
    image = np.ascontiguousarray(silhouette).view(np.uint8)
    if silhouette.dtype == np.uint8:
        # One pass in C: the least and the largest value among the nonzero pixels (the mask itself
        # selects them); a binary mask has one such value.
        least, on_value = (int(v) for v in cv2.minMaxLoc(image, image)[:2])
        if on_value == 0:
            raise QualityInputError("silhouette", "no nonzero pixel", "is empty: it has no object pixel")
        if least != on_value:
            row, col = divmod(int(np.flatnonzero((image != 0) & (image != on_value))[0]), image.shape[1])
            raise QualityInputError(
                "silhouette",
                f"value {int(image[row, col])} at row {row}, col {col} beside 0 and {on_value}",
                "must be binary (0 and one object value)",
            )
    elif not cv2.hasNonZero(image):  # stops at the first object pixel
        raise QualityInputError("silhouette", "no True pixel", "is empty: it has no object pixel")
    height, width = image.shape

    try:
        given = np.asarray(poses)
    except (TypeError, ValueError) as exc:  # ragged nested lists
        raise QualityInputError("poses", type(poses).__name__, "must be an (N, 3) array") from exc
    real = given.dtype.kind in "iuf"  # integer or floating (not bool, complex, str or object)
    if given.ndim != 2 or given.shape[1] != 3 or not real:
        raise QualityInputError("poses", _describe(given), "must be an (N, 3) real array of (x_px, y_px, theta_rad)")
    poses = given.astype(np.float64)
    if len(poses):
        # Cheap in the common case (all good): two reductions, the search for the culprit after.
        low, high = poses.min(axis=0), poses.max(axis=0)
        if not np.isfinite(low + high).all():
            k, col = np.argwhere(~np.isfinite(poses))[0]
            raise QualityInputError(f"poses[{k}, {col}]", repr(float(poses[k, col])), "must be finite")
        for col, name, size in ((0, "x_px", width), (1, "y_px", height)):
            if low[col] < 0 or high[col] > size - 1:
                k = int(np.flatnonzero((poses[:, col] < 0) | (poses[:, col] > size - 1))[0])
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
    if finger_thickness_px is None:
        t = default_finger_thickness_px(r)
    else:
        if isinstance(finger_thickness_px, bool) or not isinstance(finger_thickness_px, numbers.Real):
            raise QualityInputError("finger_thickness_px", repr(finger_thickness_px), "must be a real number of pixels")
        t = float(finger_thickness_px)
        if not (math.isfinite(t) and 0.0 <= t <= MAX_WIDTH_PX):
            raise QualityInputError("finger_thickness_px", repr(finger_thickness_px),
                                    f"must be a finite number of pixels in [0, {MAX_WIDTH_PX:g}]")
    return QualityInputs(image=image, poses=poses, open_width_px=r, finger_width_px=w, n_lines=n,
                         finger_thickness_px=t)


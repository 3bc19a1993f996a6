"""The one place where inputs of the assisted velocity control are checked.

Every bad input raises :class:`AssistedInputError` (a ``ValueError``) naming the argument, before
any state changes: a refused call leaves the controller exactly as it was.
"""
from __future__ import annotations

import math
import numbers

import numpy as np

RIGID_TOL = 1e-6
"""[choice] |R^T R - I| and |det R - 1| above this make a pose non-rigid: poses arrive as float64
from the driver (orthonormal to ~1e-15); a float32 round trip stays below ~1e-7."""


class AssistedInputError(ValueError):
    """Bad input to the assisted velocity control. ``field`` names the argument, ``value`` is what
    was given (for arrays: a short description or the offending entry)."""

    def __init__(self, field: str, value: object, message: str) -> None:
        super().__init__(f"{field}: {message} (got {value})")
        self.field = field
        self.value = value


def _describe(a: np.ndarray) -> str:
    return f"array of shape {a.shape} and dtype {a.dtype}"


def check_time(t_s: object, previous_t_s: float | None) -> float:
    """A finite clock reading in seconds that does not run backwards."""
    if isinstance(t_s, (bool, np.bool_)) or not isinstance(t_s, numbers.Real):
        raise AssistedInputError("t_s", repr(t_s), "must be a real number of seconds")
    t = float(t_s)
    if not math.isfinite(t):
        raise AssistedInputError("t_s", repr(t_s), "must be finite")
    if previous_t_s is not None and t < previous_t_s:
        raise AssistedInputError("t_s", repr(t_s),
                                 f"must not run backwards (the previous step was at {previous_t_s!r} s)")
    return t


def check_inputs(inputs: object) -> tuple[int, int, int]:
    """Three channels (c1, c2, c3), each -1, 0 or 1 (sec. 7.2, eq. 7.2)."""
    if isinstance(inputs, (str, bytes)) or not hasattr(inputs, "__len__") or len(inputs) != 3:
        raise AssistedInputError("inputs", repr(inputs), "must be three values (c1, c2, c3)")
    out = []
    for i, c in enumerate(inputs, start=1):
        if isinstance(c, (bool, np.bool_)) or not isinstance(c, numbers.Real) or c not in (-1, 0, 1):
            raise AssistedInputError(f"inputs.c{i}", repr(c), "must be -1, 0 or 1")
        out.append(int(c))
    return out[0], out[1], out[2]


def check_pose(T: object, field: str) -> np.ndarray:
    """A finite rigid 4x4 homogeneous transform, as float64."""
    try:
        a = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        raise AssistedInputError(field, repr(T)[:80], "must be a 4x4 array of numbers") from None
    if a.shape != (4, 4):
        raise AssistedInputError(field, _describe(a), "must be a 4x4 homogeneous transform")
    if not np.all(np.isfinite(a)):
        raise AssistedInputError(field, _describe(a), "must be finite (it holds NaN or infinity)")
    if np.max(np.abs(a[3] - [0.0, 0.0, 0.0, 1.0])) > RIGID_TOL:
        raise AssistedInputError(field, a[3].tolist(), "last row must be [0, 0, 0, 1]")
    R = a[:3, :3]
    if np.max(np.abs(R.T @ R - np.eye(3))) > RIGID_TOL or abs(np.linalg.det(R) - 1.0) > RIGID_TOL:
        raise AssistedInputError(field, R.round(6).tolist(), "rotation part must be orthonormal with det +1")
    return a


def check_point(p: object, field: str) -> np.ndarray:
    """A finite 3-vector, as float64."""
    try:
        a = np.asarray(p, dtype=np.float64)
    except (TypeError, ValueError):
        raise AssistedInputError(field, repr(p)[:80], "must be three numbers (metres)") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise AssistedInputError(field, _describe(a) if a.shape != (3,) else a.tolist(),
                                 "must be three finite numbers (metres)")
    return a


def check_bool(value: object, field: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise AssistedInputError(field, repr(value), "must be True or False")
    return bool(value)

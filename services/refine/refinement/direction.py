"""Grasp direction refinement (dissertation sec. 6.1): pitch and yaw about the contact-centre frame.

Each of the n iterations of eq. (6.3) crops the object cloud with the ROI of eq. (6.9), finds the
approach surface's inclination angles and turns the pitch (eqs. 6.12-6.13), then finds the contact
surfaces' angles on the pitch-refined pose and turns the yaw (eqs. 6.14-6.16). Both turns are about
the contact-centre frame C, d_c in front of G (eq. 6.7), so the contact points stay where they are.

Surface angles (sec. 6.1.1). The refined ROI (the bounding box of the object points in V_roi) is
cut into slices along the main axis (pitch: x, yaw: y) and each slice into bins along the second
axis (pitch: y, yaw: z). The approach surface point of a bin is its smallest-z point; the contact
surface points are each bin's smallest- and largest-x points, given to the left or right surface
by which slice extreme (reference point) they are nearer. In each slice, the separation point
(nearest the palm, resp. smallest / largest x) splits the surface points into a negative and a
positive segment; the segment's angle is the smallest Gaussian-KDE cluster centre of the angles
(eq. 6.11) of the vectors (eq. 6.10) from the separation point to its points. The slices' angles are
clustered again for the whole surface. Too few points: the special values -2 / +2.

[choice] The separation point is the middle one of the surface points within SEPARATION_TOLERANCE_M
of the extreme, not the single most extreme point, whose place on a flat face is set by the noise
(see params.py). Its segments can then hold angles of the other sign: a face tilted by less than
the noise band shows its tilt on both segments. Eq. (6.13)'s "similar angles: no pitch change"
is therefore applied to pairs of opposite sign only (a symmetric surface, as the dissertation means
it); eqs. (6.14)-(6.16) need no change (a one-signed pair averages to the face's tilt).

Signs: a positive angle is a positive turn about x (pitch) or y (yaw) that aligns the gripper with
that segment. The negative segment is, for the approach surface, the points at smaller y than the
separation point; for the left contact surface (smallest x) the points at smaller z; for the right
one (largest x) the points at larger z.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.core.gripper import GRIPPER, Gripper2F85

from .density import main_centre, smallest_centre
from .geometry import rot_x, rot_y, to_frame, translation
from .params import (
    ANGLE_SIMILARITY_RAD,
    DIRECTION_ITERATIONS,
    MIN_SEGMENT_POINTS,
    MIN_SLICE_FRACTION,
    SEPARATION_TOLERANCE_M,
    NO_DATA_NEGATIVE,
    NO_DATA_POSITIVE,
    PITCH_STEP_MAX_RAD,
    SLICE_THICKNESS_M,
    SURFACE_BIN_M,
    YAW_MAX_CONFIDENT_RAD,
    YAW_MAX_UNSURE_RAD,
    YAW_TOTAL_MAX_RAD,
)


@dataclass(frozen=True)
class SurfaceAngles:
    """theta^- and theta^+ of one surface (radians), or the special values -2 / +2."""

    negative_rad: float = NO_DATA_NEGATIVE
    positive_rad: float = NO_DATA_POSITIVE

    @property
    def has_data(self) -> bool:
        return self.negative_rad != NO_DATA_NEGATIVE or self.positive_rad != NO_DATA_POSITIVE


NO_SURFACE = SurfaceAngles()


@dataclass(frozen=True)
class DirectionStep:
    """One iteration of eq. (6.4): the angles found and the turns made."""

    pitch_rad: float
    yaw_rad: float
    approach: SurfaceAngles
    left_contact: SurfaceAngles
    right_contact: SurfaceAngles
    roi_points: int
    """Object points in V_roi (eq. 6.9) at the start of the iteration."""


@dataclass(frozen=True)
class DirectionResult:
    T_base_grasp: np.ndarray
    """^B T_DR of eq. (6.3)."""
    steps: tuple[DirectionStep, ...]

    @property
    def pitch_rad(self) -> float:
        return float(sum(s.pitch_rad for s in self.steps))

    @property
    def yaw_rad(self) -> float:
        return float(sum(s.yaw_rad for s in self.steps))

    @property
    def no_surface_data(self) -> bool:
        """The first iteration found no approach and no contact surface (the direction is kept)."""
        s = self.steps[0]
        return not (s.approach.has_data or s.left_contact.has_data or s.right_contact.has_data)


# --- the decisions of sec. 6.1.2 -------------------------------------------------------------------
def _minmg(a: float, b: float) -> float:
    """The input of smaller magnitude (eq. 6.13)."""
    return a if abs(a) <= abs(b) else b


def _maxmg(a: float, b: float) -> float:
    """The input of larger magnitude (eq. 6.16)."""
    return a if abs(a) >= abs(b) else b


def _is_special(angle_rad: float) -> bool:
    return angle_rad in (NO_DATA_NEGATIVE, NO_DATA_POSITIVE)


def pitch_change(approach: SurfaceAngles) -> float:
    """d theta_x of eqs. (6.12)-(6.13).

    Zero when both angles are special (no surface data) or are a symmetric pair (rule 1 of sec.
    6.1.2: the "|theta^- - theta^+| <= 0.175" of eq. 6.13 compares magnitudes, since a sphere's
    equal-and-opposite angles must give 0); else the smaller-magnitude angle, limited to
    +-theta_pmax (the "min" of eq. 6.12 is a limit on the magnitude: a negative change is limited
    too). With the separation point of _separation, a face tilted by less than the noise band can
    show its tilt on both segments (both angles of one sign): that is no symmetric pair, and the
    face's tilt is the answer."""
    m, p = approach.negative_rad, approach.positive_rad
    if _is_special(m) and _is_special(p):
        return 0.0
    if m <= 0.0 <= p and abs(abs(m) - abs(p)) <= ANGLE_SIMILARITY_RAD:
        return 0.0
    return float(np.clip(_minmg(m, p), -PITCH_STEP_MAX_RAD, PITCH_STEP_MAX_RAD))


def yaw_change(left: SurfaceAngles, right: SurfaceAngles) -> float:
    """d theta_y of eqs. (6.14)-(6.16) from the left and right contact surfaces' angles."""
    initial = []
    for l_angle, r_angle in ((left.negative_rad, right.negative_rad), (left.positive_rad, right.positive_rad)):
        # eq. (6.14): no overall angle unless both contact surfaces have one on this side
        overall = 0.0 if _is_special(l_angle) or _is_special(r_angle) else _minmg(l_angle, r_angle)
        # eq. (6.15): a loose limit when the two sides agree, a strict one when not ("min max" =
        # clip to +-limit)
        limit = YAW_MAX_CONFIDENT_RAD if abs(l_angle - r_angle) < ANGLE_SIMILARITY_RAD else YAW_MAX_UNSURE_RAD
        initial.append(float(np.clip(overall, -limit, limit)))
    d_neg, d_pos = initial
    if d_neg == 0.0 or d_pos == 0.0:  # eq. (6.16), case 1
        return _maxmg(d_neg, d_pos)
    if abs(d_pos - abs(d_neg)) < ANGLE_SIMILARITY_RAD:  # case 2: symmetric about the separation normal
        return 0.5 * (d_neg + d_pos)
    return _minmg(d_neg, d_pos)  # case 3


# --- the surface angles of sec. 6.1.1 --------------------------------------------------------------
def _grid_index(values: np.ndarray, cell_m: float) -> tuple[np.ndarray, int]:
    """Cells of about ``cell_m`` splitting [min, max] of the values evenly (the refined ROI's extent)."""
    lo, extent = values.min(), np.ptp(values)
    n = max(1, int(round(extent / cell_m)))
    index = ((values - lo) * (n / extent)).astype(np.intp) if extent > 0 else np.zeros(len(values), np.intp)
    return np.minimum(index, n - 1), n


def _cell_argmin(cell: np.ndarray, key: np.ndarray, n_cells: int) -> np.ndarray:
    """(n_cells,) index of the point of smallest ``key`` in each cell, -1 where a cell is empty."""
    order = np.lexsort((key, cell))
    sorted_cell = cell[order]
    first = np.ones(len(order), bool)
    first[1:] = sorted_cell[1:] != sorted_cell[:-1]
    out = np.full(n_cells, -1, np.intp)
    out[sorted_cell[first]] = order[first]
    return out


def _separation(a: np.ndarray, b: np.ndarray, orientation: np.ndarray) -> np.ndarray:
    """(S,) bin of each slice's separation point: of the surface points within
    SEPARATION_TOLERANCE_M of the extreme b (smallest for orientation +1, largest for -1), the one
    at the median a."""
    key = np.where(np.isnan(b), np.inf, orientation * b)
    near = key <= key.min(axis=1, keepdims=True) + SEPARATION_TOLERANCE_M
    order = np.argsort(np.where(near, a, np.inf), axis=1)  # near points first, by a
    middle = (near.sum(axis=1) - 1) // 2
    return order[np.arange(len(a)), np.maximum(middle, 0)]


def _surface_angles(a: np.ndarray, b: np.ndarray, orientation: np.ndarray) -> list[SurfaceAngles]:
    """theta^- and theta^+ of each of U surfaces from their (U, S slices, K bins) surface points
    (a, b), NaN where a bin has none; ``orientation`` (U,) +1 where b grows away from the
    separation point (approach: z, left contact: x), -1 where it shrinks (right contact: x)."""
    n_surfaces, n_slices, _ = a.shape
    a, b = a.reshape(n_surfaces * n_slices, -1), b.reshape(n_surfaces * n_slices, -1)
    orientation = np.repeat(orientation, n_slices)[:, None]
    sep = _separation(a, b, orientation)
    rows = np.arange(len(a))
    da = a - a[rows, sep][:, None]  # eq. (6.10)
    db = b - b[rows, sep][:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = np.arctan(db / da)  # eq. (6.11), in [-pi/2, pi/2]
    side = orientation * da
    per_slice = np.stack([np.where(side < 0, alpha, np.nan), np.where(side > 0, alpha, np.nan)], axis=1)
    enough = np.isfinite(per_slice).sum(axis=-1) >= MIN_SEGMENT_POINTS  # (U S, 2)
    slice_angle = np.where(enough, smallest_centre(per_slice), np.nan).reshape(n_surfaces, n_slices, 2)
    whole = main_centre(slice_angle.transpose(0, 2, 1))  # (U, 2): the second clustering, over the slices
    slices_with_points = np.isfinite(b).any(axis=1).reshape(n_surfaces, n_slices).sum(axis=1, keepdims=True)
    outliers = enough.reshape(n_surfaces, n_slices, 2).sum(axis=1) < MIN_SLICE_FRACTION * slices_with_points
    whole[outliers] = np.nan  # "outlier pieces"
    return [SurfaceAngles(float(m) if np.isfinite(m) else NO_DATA_NEGATIVE,
                          float(p) if np.isfinite(p) else NO_DATA_POSITIVE) for m, p in whole]


def approach_angles(points_G: np.ndarray) -> SurfaceAngles:
    """theta_a^-, theta_a^+ of the approach surface from the object points in V_roi (frame G).

    Main axis x, second axis y; in each bin the smallest-z point; (a, b) = (y, z)."""
    if len(points_G) < MIN_SEGMENT_POINTS:
        return NO_SURFACE
    s, n_slices = _grid_index(points_G[:, 0], SLICE_THICKNESS_M)
    k, n_bins = _grid_index(points_G[:, 1], SURFACE_BIN_M)
    idx = _cell_argmin(s * n_bins + k, points_G[:, 2], n_slices * n_bins).reshape(n_slices, n_bins)
    y = np.where(idx >= 0, points_G[idx, 1], np.nan)
    z = np.where(idx >= 0, points_G[idx, 2], np.nan)
    return _surface_angles(y[None], z[None], np.array([1]))[0]


def contact_angles(points_G: np.ndarray) -> tuple[SurfaceAngles, SurfaceAngles]:
    """(left, right) contact surface angles from the object points in V_roi (frame G).

    Main axis y, second axis z; in each bin the smallest- and largest-x points, given to the
    surface whose reference point (the slice's smallest / largest x) is nearer along x;
    (a, b) = (z, x)."""
    if len(points_G) < MIN_SEGMENT_POINTS:
        return NO_SURFACE, NO_SURFACE
    s, n_slices = _grid_index(points_G[:, 1], SLICE_THICKNESS_M)
    k, n_bins = _grid_index(points_G[:, 2], SURFACE_BIN_M)
    cell, n_cells = s * n_bins + k, n_slices * n_bins
    i_min = _cell_argmin(cell, points_G[:, 0], n_cells).reshape(n_slices, n_bins)
    i_max = _cell_argmin(cell, -points_G[:, 0], n_cells).reshape(n_slices, n_bins)
    x_lo = np.where(i_min >= 0, points_G[i_min, 0], np.nan)
    x_hi = np.where(i_max >= 0, points_G[i_max, 0], np.nan)
    ref_left = np.where(np.isnan(x_lo), np.inf, x_lo).min(axis=1, keepdims=True)  # the slice's extremes
    ref_right = np.where(np.isnan(x_hi), -np.inf, x_hi).max(axis=1, keepdims=True)
    with np.errstate(invalid="ignore"):  # empty bins (NaN) and empty slices (inf) compare False
        is_left = np.abs(x_lo - ref_left) <= np.abs(x_lo - ref_right)
        is_right = np.abs(x_hi - ref_right) < np.abs(x_hi - ref_left)
    x_left = np.where(is_left, x_lo, np.nan)
    z_left = np.where(is_left, points_G[i_min, 2], np.nan)
    x_right = np.where(is_right, x_hi, np.nan)
    z_right = np.where(is_right, points_G[i_max, 2], np.nan)
    left, right = _surface_angles(np.stack([z_left, z_right]), np.stack([x_left, x_right]), np.array([1, -1]))
    return left, right


def refine_direction(T_base_grasp: np.ndarray, object_points_base: np.ndarray,
                     gripper: Gripper2F85 = GRIPPER) -> DirectionResult:
    """^B T_DR of eq. (6.3): up to n pitch-then-yaw iterations about the contact-centre frame.

    Stops early once an iteration turns neither angle: the next would see the same points. The yaw
    turns at most YAW_TOTAL_MAX_RAD in all [choice], as the pitch at most 35 deg."""
    T_gripper_contact = translation(z_m=gripper.contact_center_z_m)  # eq. (6.7)
    T_contact_gripper = np.linalg.inv(T_gripper_contact)
    roi = gripper.pitch_yaw_roi()  # eq. (6.9)

    def roi_points(T):
        P = to_frame(T, object_points_base)
        return P[roi.contains(P)]

    T = np.array(T_base_grasp, dtype=np.float64)
    steps = []
    yaw_total = 0.0
    for _ in range(DIRECTION_ITERATIONS):
        P = roi_points(T)
        approach = approach_angles(P)
        pitch = pitch_change(approach)
        if pitch:
            T = T @ T_gripper_contact @ rot_x(pitch) @ T_contact_gripper  # eq. (6.5)
            P_pitched = roi_points(T)
        else:
            P_pitched = P
        left, right = contact_angles(P_pitched)
        yaw = float(np.clip(yaw_change(left, right), -YAW_TOTAL_MAX_RAD - yaw_total, YAW_TOTAL_MAX_RAD - yaw_total))
        if yaw:
            T = T @ T_gripper_contact @ rot_y(yaw) @ T_contact_gripper  # eq. (6.6)
            yaw_total += yaw
        steps.append(DirectionStep(pitch, yaw, approach, left, right, len(P)))
        if not pitch and not yaw:
            break
    return DirectionResult(T, tuple(steps))

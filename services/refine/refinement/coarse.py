"""Pose projection parameters coarse adjustment (dissertation sec. 6.2), also the final safety
tuning of sec. 6.4.2 ("the same procedures as the coarse adjustment").

^DR T_PC = T_roll T_x T_y (eq. 6.17), from the object points in the grasp region V_gr (eq. 6.8):

1. Roll (eq. 6.18, 3 iterations): "make the gripper and object contact surfaces as parallel as
   possible". The dissertation turns by the angle of the vector between the two primary contact
   points (the object points nearest to each finger). That vector is the torque-free direction for
   a compact contact, but when a face is wider than the finger (h_gr = 22 mm: a box or bottle
   side) the two nearest points are the opposite ends of the finger strip, and the vector turns the
   gripper the wrong way (a box face at +10 deg gives about -12 deg; test_refinement_coarse.py). So
   the roll is the angle that makes the fingers parallel to the contact surfaces themselves: each
   side's contact profile (its nearest point in each y bin) within CONTACT_BAND_M of the primary
   contact, and at least its MIN_CONTACT_BINS nearest bins (a steep face crosses the band in
   fewer), is fitted with a line. The primary contacts' vector is kept for when neither side has
   MIN_CONTACT_BINS profile bins (an object smaller than the bins).
2. x (eq. 6.19): to the midpoint of the two primary contact points.
3. y (eq. 6.20): away from the obstacle points (scene, not the object) inside the gripper and
   forearm collision boxes: the shift in [-Y_SHIFT_MAX_M, Y_SHIFT_MAX_M] that leaves the fewest
   of them inside (the smallest such shift) while keeping hold of the object; 0 when none is
   inside or the best shift does not at least halve them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.core.collision import GripperBoxes, count_points_in_shifted_boxes, gripper_boxes
from services.core.gripper import GRIPPER, Gripper2F85

from .geometry import rot_z, to_frame, translation
from .params import (
    CONTACT_BAND_M,
    CONTACT_BIN_M,
    MIN_CONTACT_BINS,
    ROLL_ITERATIONS,
    Y_SHIFT_MAX_M,
    Y_SHIFT_MIN_CLEARED_FRACTION,
    Y_SHIFT_MIN_OBJECT_FRACTION,
    Y_SHIFT_STEP_M,
)


@dataclass(frozen=True)
class CoarseResult:
    T_base_grasp: np.ndarray
    """^B T_PC: the pose after T_roll T_x T_y (eq. 6.17)."""
    roll_rad: tuple[float, ...]
    """d theta_z of each roll iteration (eq. 6.18)."""
    roll_from_surfaces: tuple[bool, ...]
    """Per iteration: the roll came from the contact surfaces (else the primary contacts' vector)."""
    dx_m: float
    """Eq. (6.19)."""
    dy_m: float
    """Eq. (6.20)."""
    primary_contacts_G: np.ndarray | None
    """(2, 3) left and right primary contact points in the final pose's G, or None."""
    grasp_region_points: int
    """Object points in V_gr before the adjustment."""
    obstacle_points_before: int
    """Obstacle points inside the collision boxes before the y change ..."""
    obstacle_points_after: int
    """... and after it."""

    @property
    def no_grasp_region_points(self) -> bool:
        return self.grasp_region_points == 0


def _profiles(points_G: np.ndarray, gripper: Gripper2F85) -> tuple[np.ndarray, np.ndarray]:
    """(2, B, 3) the left (smallest x) and right (largest x) point of each y bin of the grasp
    region, NaN where a bin is empty; and (2, B) bool, the bins that hold a point."""
    half = gripper.grasp_region_height_m / 2
    n_bins = max(1, int(round(2 * half / CONTACT_BIN_M)))
    k = np.clip(((points_G[:, 1] + half) * (n_bins / (2 * half))).astype(np.intp), 0, n_bins - 1)
    out = np.full((2, n_bins, 3), np.nan)
    for side, key in ((0, points_G[:, 0]), (1, -points_G[:, 0])):
        order = np.lexsort((key, k))
        first = np.ones(len(order), bool)
        first[1:] = k[order][1:] != k[order][:-1]
        out[side, k[order][first]] = points_G[order[first]]
    return out, np.isfinite(out[..., 0])


def primary_contacts(points_G: np.ndarray) -> np.ndarray:
    """(2, 3): the object points nearest to the left (-x) and right (+x) finger (sec. 6.2)."""
    return np.stack([points_G[np.argmin(points_G[:, 0])], points_G[np.argmax(points_G[:, 0])]])


def roll_change(points_G: np.ndarray, gripper: Gripper2F85 = GRIPPER) -> tuple[float, bool]:
    """(d theta_z, from_surfaces) for the object points in the grasp region (frame G)."""
    profile, present = _profiles(points_G, gripper)
    slopes = []
    for side, sign in ((0, 1.0), (1, -1.0)):
        bins = np.flatnonzero(present[side])
        if len(bins) < MIN_CONTACT_BINS:
            continue
        depth = sign * profile[side, bins, 0]  # how far each profile point is from its finger
        depth -= depth.min()
        # the surface the finger meets first: within the band, and at least the nearest few bins
        nearest = np.argsort(depth, kind="stable")
        keep = bins[nearest[:max(int((depth <= CONTACT_BAND_M).sum()), MIN_CONTACT_BINS)]]
        y, x = profile[side, keep, 1], profile[side, keep, 0]
        y = y - y.mean()
        if np.dot(y, y) > 0:
            slopes.append(np.dot(y, x) / np.dot(y, y))  # least squares: the contact surface x = a + b y
    if slopes:
        # Turning by -atan(b) makes the fingers (along y) parallel to x = a + b y.
        return float(-np.mean(np.arctan(slopes))), True
    left, right = primary_contacts(points_G)
    dx, dy = right[:2] - left[:2]
    if dx <= 0:
        return 0.0, False
    return float(np.arctan2(dy, dx)), False  # the dissertation's vector between the primary contacts


def y_change(points_obstacle_G: np.ndarray, points_object_G: np.ndarray,
             gripper: Gripper2F85 = GRIPPER) -> tuple[float, int, int]:
    """(dy, obstacle points inside before, after) for the pose whose G the points are in."""
    boxes = gripper_boxes(gripper=gripper)
    before = int(count_points_in_shifted_boxes(points_obstacle_G, boxes, [0.0])[0])
    if before == 0:
        return 0.0, 0, 0
    n = int(round(Y_SHIFT_MAX_M / Y_SHIFT_STEP_M))
    dy = np.arange(-n, n + 1) * Y_SHIFT_STEP_M
    inside = count_points_in_shifted_boxes(points_obstacle_G, boxes, dy)
    # keep hold of the object: enough of its grasp-region points must stay in the region
    region = gripper.grasp_region()
    held = count_points_in_shifted_boxes(points_object_G, GripperBoxes.shared([region.lo], [region.hi], ("grasp_region",)), dy)
    allowed = held >= Y_SHIFT_MIN_OBJECT_FRACTION * held[n]            # dy[n] = 0: the pose itself
    cost = np.where(allowed, inside, np.iinfo(np.intp).max)
    best = np.flatnonzero(cost == cost.min())
    k = best[np.argmin(np.abs(dy[best]))]
    if not allowed[k] or inside[k] > (1.0 - Y_SHIFT_MIN_CLEARED_FRACTION) * before:
        return 0.0, before, before
    return float(dy[k]), before, int(inside[k])


def adjust(T_base_grasp: np.ndarray, object_points_base: np.ndarray, obstacle_points_base: np.ndarray,
           gripper: Gripper2F85 = GRIPPER) -> CoarseResult:
    """^B T_PC = ^B T_DR T_roll T_x T_y (eq. 6.17)."""
    region = gripper.grasp_region()

    def region_points(T):
        P = to_frame(T, object_points_base)
        return P[region.contains(P)]

    T = np.array(T_base_grasp, dtype=np.float64)
    P = region_points(T)
    n_region = len(P)
    rolls, from_surfaces = [], []
    for _ in range(ROLL_ITERATIONS):
        if len(P) < 2:
            break
        d_roll, surfaces = roll_change(P, gripper)
        rolls.append(d_roll)
        from_surfaces.append(surfaces)
        if d_roll == 0.0:
            break
        T = T @ rot_z(d_roll)  # eq. (6.18)
        P = region_points(T)

    dx, contacts = 0.0, None
    if len(P):
        contacts = primary_contacts(P)
        dx = float(contacts[:, 0].mean())
        T = T @ translation(x_m=dx)  # eq. (6.19)
        contacts = contacts - (dx, 0.0, 0.0)

    dy, before, after = y_change(to_frame(T, obstacle_points_base), to_frame(T, object_points_base), gripper)
    if dy:
        T = T @ translation(y_m=dy)  # eq. (6.20)
        contacts = None if contacts is None else contacts - (0.0, dy, 0.0)
    return CoarseResult(T, tuple(rolls), tuple(from_surfaces), dx, dy, contacts, n_region, before, after)

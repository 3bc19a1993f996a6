"""Synthetic scenes for the refinement tests: clouds in the base frame (table top at z = 0) and an
initial grasp. Built from services.refine.refinement.synthetic."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from services.core.gripper import GRIPPER
from services.refine.refinement import synthetic as S

G = GRIPPER


@dataclass(frozen=True)
class Case:
    obj: np.ndarray
    scene: np.ndarray
    T: np.ndarray
    reference: np.ndarray | None = None  # a direction the test checks against


def _with_table(obj: np.ndarray, rng: np.random.Generator, *more: np.ndarray) -> np.ndarray:
    return np.concatenate([S.table(rng, hidden_by=[obj, *more]), obj, *more])


def tilted_box(tilt_deg: float, seed: int = 0) -> Case:
    """A box whose top face is tilted about base x, and a straight-down grasp on it. reference:
    the approach that is normal to the top face."""
    rng = np.random.default_rng(seed)
    R = Rotation.from_euler("x", tilt_deg, degrees=True).as_matrix()
    obj = S.box((0.06, 0.06, 0.05), S.pose((0.5, 0.0, 0.06), R), rng)
    T = S.top_down((0.5, 0.0, 0.06 + 0.025 + 0.015))
    return Case(obj, _with_table(obj, rng), T, -R[:, 2])


def lying_can(yaw_deg: float, seed: int = 0, radius: float = 0.03, length: float = 0.06) -> Case:
    """A can lying along base y, grasped from the side across its end caps, the approach turned
    by yaw_deg about the vertical. reference: the can's axis (where x_G should point)."""
    rng = np.random.default_rng(seed)
    obj = S.cylinder(radius, length, S.pose((0.5, 0.0, radius), Rotation.from_euler("x", 90, degrees=True).as_matrix()), rng)
    a = np.radians(yaw_deg)
    approach = np.array([np.cos(a), np.sin(a), 0.0])
    T = S.side(np.array([0.5, 0.0, radius]) - approach * G.contact_center_z_m, approach_xy=approach[:2])
    return Case(obj, _with_table(obj, rng), T, np.array([0.0, 1.0, 0.0]))


def upright_box_side(yaw_deg: float, seed: int = 0) -> Case:
    """A standing box grasped from the side at mid-height, the approach turned by yaw_deg.
    reference: the box's face normal along base x (where the approach should point)."""
    rng = np.random.default_rng(seed)
    obj = S.box((0.05, 0.06, 0.1), S.pose((0.5, 0.0, 0.05)), rng)
    a = np.radians(yaw_deg)
    approach = np.array([np.cos(a), np.sin(a), 0.0])
    T = S.side(np.array([0.5, 0.0, 0.05]) - approach * (0.025 + 0.005), approach_xy=approach[:2])
    return Case(obj, _with_table(obj, rng), T, np.array([1.0, 0.0, 0.0]))


def upright_cylinder_side(offset_m: float = 0.0, seed: int = 0, radius_m: float = 0.033) -> Case:
    """A standing cylinder (a bottle; axis at x = 0.5, y = 0) grasped from the side at mid-height,
    approaching along base +x."""
    rng = np.random.default_rng(seed)
    obj = S.cylinder(radius_m, 0.12, S.pose((0.5, 0.0, 0.06)), rng)
    T = S.side((0.5 - radius_m + 0.003 - G.contact_center_z_m, offset_m, 0.06))
    return Case(obj, _with_table(obj, rng), T, np.array([1.0, 0.0, 0.0]))


def box_top_down(size=(0.06, 0.05, 0.05), yaw_deg: float = 0.0, grasp_xy=(0.5, 0.0), roll_deg: float = 0.0,
                 tips_below_top_m: float = 0.02, seed: int = 0, neighbours=()) -> Case:
    """A standing box (centre (0.5, 0)) and a straight-down grasp with its fingertips
    tips_below_top_m under the box top (negative: above it)."""
    obj, scene = S.box_on_table(seed, size, yaw_rad=np.radians(yaw_deg), neighbours=neighbours)
    r = np.radians(roll_deg)
    T = S.top_down((*grasp_xy, size[2] - tips_below_top_m + G.fingertip_z_m), closing_xy=(np.cos(r), np.sin(r)))
    return Case(obj, scene, T)


def fingertip_z(T: np.ndarray) -> float:
    """Base z of the fingertips of a grasp (its G point (0, 0, g_fz))."""
    return float((T @ (0.0, 0.0, G.fingertip_z_m, 1.0))[2])


def palm_z(T: np.ndarray) -> float:
    return float((T @ (0.0, 0.0, -G.palm_z_m, 1.0))[2])


def angle_deg(u, v) -> float:
    u, v = np.asarray(u, float), np.asarray(v, float)
    return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(u, v)), np.dot(u, v))))


def line_angle_deg(u, v) -> float:
    """Angle between two lines (direction sign ignored), degrees in [0, 90]."""
    a = angle_deg(u, v)
    return min(a, 180.0 - a)


def cup_on_table(seed: int = 0, radius_m: float = 0.037, wall_m: float = 0.003, height_m: float = 0.09,
                 centre_xy=(0.5, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """(object cloud, scene cloud) of an open cup standing on the table: outer and inner wall, rim
    and the bottom inside, as a two-view fused cloud from above sees it."""
    rng = np.random.default_rng(seed)
    mid = S.pose((*centre_xy, height_m / 2))

    def wall(r):  # the side only: drop the caps that S.cylinder adds
        pts = S.cylinder(r, height_m, mid, rng, noise_m=0.0)
        return pts[np.abs(np.hypot(*(pts[:, :2] - centre_xy).T) - r) < 1e-9]

    n = int(S.DENSITY_PER_M2 * np.pi * (radius_m**2 - (radius_m - wall_m) ** 2))
    a, rr = rng.uniform(0, 2 * np.pi, n), np.sqrt(rng.uniform((radius_m - wall_m) ** 2, radius_m**2, n))
    rim = np.column_stack([centre_xy[0] + rr * np.cos(a), centre_xy[1] + rr * np.sin(a), np.full(n, height_m)])
    m = int(S.DENSITY_PER_M2 * np.pi * (radius_m - wall_m) ** 2)
    a, rr = rng.uniform(0, 2 * np.pi, m), (radius_m - wall_m) * np.sqrt(rng.uniform(0, 1, m))
    bottom = np.column_stack([centre_xy[0] + rr * np.cos(a), centre_xy[1] + rr * np.sin(a), np.full(m, 0.004)])
    obj = np.concatenate([wall(radius_m), wall(radius_m - wall_m), rim, bottom])
    obj = obj + rng.normal(0.0, S.NOISE_M, obj.shape)
    return obj, _with_table(obj, rng)

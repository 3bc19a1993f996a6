"""Frames and the elementary transforms of chapter 6.

Every pose is a 4x4 homogeneous matrix ``T_base_gripper`` that maps points of the gripper frame G
(z = approach, x = closing direction, y = along the finger width) to the base frame B. A change
found in G is applied on the right: ``T_new = T @ dT`` (eqs. 6.1-6.2).
"""
from __future__ import annotations

import numpy as np


def to_frame(T_base_frame: np.ndarray, points_base: np.ndarray) -> np.ndarray:
    """(N, 3) base points expressed in the frame T_base_frame maps from: R^T (p - t)."""
    return (points_base - T_base_frame[:3, 3]) @ T_base_frame[:3, :3]


def translation(x_m: float = 0.0, y_m: float = 0.0, z_m: float = 0.0) -> np.ndarray:
    """Eqs. (6.7), (6.19), (6.20), (6.30): a pure translation."""
    T = np.eye(4)
    T[:3, 3] = (x_m, y_m, z_m)
    return T


def rot_x(angle_rad: float) -> np.ndarray:
    """Eq. (6.5): the pitch change, about x."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    T = np.eye(4)
    T[1:3, 1:3] = ((c, -s), (s, c))
    return T


def rot_y(angle_rad: float) -> np.ndarray:
    """Eq. (6.6): the yaw change, about y."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    T = np.eye(4)
    T[0, 0], T[0, 2], T[2, 0], T[2, 2] = c, s, -s, c
    return T


def rot_z(angle_rad: float) -> np.ndarray:
    """Eq. (6.18): the roll change, about z."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    T = np.eye(4)
    T[:2, :2] = ((c, -s), (s, c))
    return T


def planar(x_m: float, y_m: float, theta_rad: float) -> np.ndarray:
    """A change of the pose projection parameters (x, y, theta_z) in the grasp plane: move the
    centre to (x, y) of G, then turn about the new z (sec. 6.4)."""
    return translation(x_m, y_m) @ rot_z(theta_rad)


def angle_between(u: np.ndarray, v: np.ndarray) -> float:
    """Angle between two 3-vectors, radians in [0, pi]."""
    return float(np.arctan2(np.linalg.norm(np.cross(u, v)), np.dot(u, v)))

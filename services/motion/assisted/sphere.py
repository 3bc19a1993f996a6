"""The virtual sphere of the grasp-direction mode (dissertation sec. 7.2, eqs 7.3-7.18).

The sphere is centred on the selected object point; the gripper frame G sits on it at spherical
coordinates (phi, theta, r) of the object frame {O}, its z axis pointing at the centre. The user's
rates (phi', theta', r') of eq. (7.2) become the twist of G in the base frame B through
J = [J_v; J_w] (eq. 7.18).

Angular Jacobian: what the controller uses, and why it is not eqs (7.13)-(7.17) as printed
------------------------------------------------------------------------------------------------
Eqs (7.13)-(7.17) turn G about its own y axis (yaw, eq. 7.12) at phi' and about its -x axis (pitch,
eq. 7.11) at theta'. Differentiating the sphere parametrization shows that this does not keep G
pointing at the centre:
  * the position moves around the centre at r sin(theta) phi' (eq. 7.4), so the pointing direction
    turns at sin(theta) phi', not phi': at the top-down pre-grasp (theta = gamma = 30 deg) the
    printed yaw turns the gripper twice as fast as it moves around the object;
  * G's x axis of eq. (7.11) is horizontal in B, the sphere's meridians are not (they are tilted by
    gamma), so off the meridian phi = 180 deg the printed axes are also turned against the motion;
  * at top-down the gripper's z axis is parallel to B's z: L_2x = 0 and eqs (7.11)-(7.15) are 0/0,
    exactly at the default pre-grasp pose.
:func:`angular_jacobian` is the exact rate instead: the rotation that keeps z_G = -P/r (eq. 7.10)
on the centre with no roll about z_G (the text: the roll "is not controlled in the direction
control mode"). From z_G = -P_hat, w = z_G x dz_G/dt = P_hat x dP_hat/dt, and with
dP_hat/dt = sin(theta) e_phi phi' + e_theta theta' (eq. 7.4 divided by r):

    O_w = -sin(theta) e_theta phi' + e_phi theta',   B_w = B_R_O O_w          (as eq. 7.13)
    e_theta = [c(phi) c(theta), s(phi) c(theta), -s(theta)],  e_phi = [-s(phi), c(phi), 0]

It is never singular (there is no L_2x), and with r' = 0 the twist is exactly a rigid rotation of G
about the object point, v = w x (p - o): the direction mode turns the gripper about the object, and
whatever offset the finetuning left is kept. On the meridian phi = 180 deg (the vertical plane
through the base and the object) its pitch column equals the printed one between top-down and the
side grasp (theta > gamma) and is its opposite beyond top-down (theta < gamma, where x_G of
eq. 7.11 flips); with gamma = 0 its yaw column is the printed one times sin(theta). The printed
form is kept as :func:`angular_jacobian_printed` for reference and comparison (tests pin all this).

All functions broadcast over arrays of phi, theta, r; matrices come out with shape (..., 3, 3).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial.transform import Rotation

from .checks import AssistedInputError, check_point
from .params import GAMMA_RAD, MIN_HORIZONTAL_DISTANCE_M

L2X_MIN = 1e-9
"""Below this |O_z_B x O_z_G| the gripper x axis of eq. (7.11) is undefined (G's z axis is vertical)."""


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class ObjectFrame:
    """The object frame {O} of sec. 7.2: origin at the selected point (x_o, y_o, z_o) in B, turned by
    alpha about z and then by gamma about the new y (eqs 7.6, 7.7)."""

    origin_base_m: np.ndarray
    alpha_rad: float
    gamma_rad: float

    @classmethod
    def at(cls, point_base_m: object, gamma_rad: float = GAMMA_RAD) -> "ObjectFrame":
        """{O} for the object point in B; alpha by eq. (7.7) puts O's x axis in the vertical plane
        through B's z axis and the point."""
        p = check_point(point_base_m, "point_base_m")
        horizontal_m = float(np.hypot(p[0], p[1]))
        if horizontal_m < MIN_HORIZONTAL_DISTANCE_M:
            raise AssistedInputError("point_base_m", p.tolist(), f"must be at least {MIN_HORIZONTAL_DISTANCE_M} m "
                                     "from the base's z axis (eq. 7.7 divides by its horizontal distance)")
        p.setflags(write=False)
        return cls(p, float(np.arctan2(p[1], p[0])), float(gamma_rad))  # eq. (7.7)

    @cached_property
    def R_base_object(self) -> np.ndarray:
        """B_R_O = R_z(alpha) R_y(gamma), eq. (7.6) (read-only)."""
        R = Rotation.from_euler("ZY", [self.alpha_rad, self.gamma_rad]).as_matrix()
        R.setflags(write=False)
        return R

    @property
    def T_base_object(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R_base_object
        T[:3, 3] = self.origin_base_m
        return T

    def position_base(self, phi_rad, theta_rad, r_m) -> np.ndarray:
        """(..., 3) points in B at spherical coordinates of {O} (eq. 7.3 mapped to B)."""
        return sphere_point(phi_rad, theta_rad, r_m) @ self.R_base_object.T + self.origin_base_m

    def coordinates(self, p_base_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(phi, theta, r) of points in B: eq. (7.3) inverted; phi in (-pi, pi], theta in [0, pi]."""
        p_O = (np.asarray(p_base_m, dtype=np.float64) - self.origin_base_m) @ self.R_base_object
        r = np.linalg.norm(p_O, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            theta = np.arccos(np.clip(np.where(r > 0, p_O[..., 2] / r, 1.0), -1.0, 1.0))
        return np.arctan2(p_O[..., 1], p_O[..., 0]), theta, r


def _arrays(*values) -> list[np.ndarray]:
    """The values as float64 arrays broadcast to one shape."""
    return np.broadcast_arrays(*[np.asarray(v, dtype=np.float64) for v in values])


def _matrix(rows) -> np.ndarray:
    """(..., 3, 3) from nine broadcastable entries given row by row."""
    entries = np.broadcast_arrays(*[np.asarray(e, dtype=np.float64) for row in rows for e in row])
    return np.stack(entries, axis=-1).reshape(entries[0].shape + (3, 3))


def sphere_point(phi_rad, theta_rad, r_m) -> np.ndarray:
    """O_P = r [c(phi) s(theta), s(phi) s(theta), c(theta)], eq. (7.3); shape (..., 3)."""
    phi, theta, r = _arrays(phi_rad, theta_rad, r_m)
    st = np.sin(theta)
    return np.stack([r * np.cos(phi) * st, r * np.sin(phi) * st, r * np.cos(theta)], axis=-1)


def gripper_axes_object(phi_rad, theta_rad, gamma_rad: float = GAMMA_RAD) -> np.ndarray:
    """O_R_G = [x_G, y_G, z_G] (columns) of eqs (7.10)-(7.12), as printed; shape (..., 3, 3).

    Raises :class:`AssistedInputError` where L_2x = 0 (G's z axis vertical: top-down, where x_G is
    undefined)."""
    phi, theta = _arrays(phi_rad, theta_rad)
    sp, cp, st, ct = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    sg, cg = np.sin(gamma_rad), np.cos(gamma_rad)
    z = np.stack([-cp * st, -sp * st, -ct], axis=-1)                                      # eq. (7.10)
    x = np.stack([cg * sp * st, -cg * cp * st - sg * ct, sg * sp * st], axis=-1)          # eq. (7.11) * L_2x
    y = np.stack([-sg * sp**2 * st**2 - cg * cp * st * ct - sg * ct**2,                    # eq. (7.12) * L_2x
                  sg * sp * cp * st**2 - cg * sp * st * ct,
                  cg * cp**2 * st**2 + sg * cp * st * ct + cg * sp**2 * st**2], axis=-1)
    l2x = np.linalg.norm(x, axis=-1, keepdims=True)
    if np.any(l2x < L2X_MIN):
        raise AssistedInputError("theta_rad", "L_2x = 0", "the gripper x axis of eq. (7.11) is undefined where "
                                 "the gripper's z axis is vertical (top-down)")
    return np.stack([x / l2x, y / l2x, z], axis=-1)


def gripper_pose(frame: ObjectFrame, phi_rad, theta_rad, r_m) -> np.ndarray:
    """T_base_gripper on the sphere: position by eq. (7.3), axes by eqs (7.10)-(7.12), mapped to B
    with {O} (eq. 7.6); shape (..., 4, 4). The parametrization the Jacobians differentiate."""
    R = frame.R_base_object @ gripper_axes_object(phi_rad, theta_rad, frame.gamma_rad)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = frame.position_base(phi_rad, theta_rad, r_m)
    T[..., 3, 3] = 1.0
    return T


def linear_jacobian(frame: ObjectFrame, phi_rad, theta_rad, r_m) -> np.ndarray:
    """J_v of eq. (7.9), as printed: B_v = J_v [phi', theta', r']; shape (..., 3, 3)."""
    phi, theta, r = _arrays(phi_rad, theta_rad, r_m)
    sp, cp, st, ct = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    sa, ca, sg, cg = np.sin(frame.alpha_rad), np.cos(frame.alpha_rad), np.sin(frame.gamma_rad), np.cos(frame.gamma_rad)
    return _matrix([
        [-(cg * ca * sp + sa * cp) * st * r,
         (cg * ca * cp * ct - sa * sp * ct - sg * ca * st) * r,
         cg * ca * cp * st - sa * sp * st + sg * ca * ct],
        [(ca * cp - cg * sa * sp) * st * r,
         (cg * sa * cp * ct + ca * sp * ct - sg * sa * st) * r,
         cg * sa * cp * st + ca * sp * st + sg * sa * ct],
        [sg * sp * st * r,
         -(sg * cp * ct + cg * st) * r,
         cg * ct - sg * cp * st],
    ])


def angular_jacobian(frame: ObjectFrame, phi_rad, theta_rad) -> np.ndarray:
    """J_w used by the controller: B_w = J_w [phi', theta', r'] keeps z_G (eq. 7.10) on the centre
    with no roll about it (see the module docstring); B_R_O [-s(theta) e_theta, e_phi, 0]."""
    phi, theta = _arrays(phi_rad, theta_rad)
    sp, cp, st, ct = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    zero = np.zeros_like(sp)
    J_O = _matrix([[-st * cp * ct, -sp, zero],
                   [-st * sp * ct, cp, zero],
                   [st * st, zero, zero]])
    return frame.R_base_object @ J_O


def angular_jacobian_printed(frame: ObjectFrame, phi_rad, theta_rad) -> np.ndarray:
    """J_w of eqs (7.13)-(7.17), as printed: columns B_R_O e_yaw (eq. 7.14, e_yaw = y_G of 7.12),
    B_R_O e_pitch (eq. 7.15, e_pitch = -x_G of 7.11) and 0. For reference only: it does not keep
    the gripper pointing at the centre and is undefined at top-down (see the module docstring)."""
    axes = gripper_axes_object(phi_rad, theta_rad, frame.gamma_rad)
    J_O = np.stack([axes[..., 1], -axes[..., 0], np.zeros_like(axes[..., 0])], axis=-1)  # eq. (7.17)
    return frame.R_base_object @ J_O


def jacobian(frame: ObjectFrame, phi_rad, theta_rad, r_m) -> np.ndarray:
    """J = [J_v; J_w] of eq. (7.18); shape (..., 6, 3): twist (v, w) of G in B = J [phi', theta', r']."""
    return np.concatenate([linear_jacobian(frame, phi_rad, theta_rad, r_m),
                           angular_jacobian(frame, phi_rad, theta_rad)], axis=-2)

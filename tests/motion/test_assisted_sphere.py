"""The virtual sphere (sec. 7.2): object frame (eqs 7.6, 7.7), parametrization (7.3, 7.10-7.12) and
the Jacobians (7.9, 7.13-7.18), checked against numerical differentiation of the parametrization."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from services.motion.assisted import AssistedInputError, ObjectFrame
from services.motion.assisted.params import GAMMA_RAD
from services.motion.assisted.sphere import (angular_jacobian, angular_jacobian_printed, gripper_axes_object,
                                             gripper_pose, jacobian, linear_jacobian, sphere_point)

H = 1e-6  # central-difference step: truncation ~1e-12, rounding ~1e-10

phis = st.floats(-math.pi, math.pi)
thetas = st.floats(0.05, math.pi - 0.05)
radii = st.floats(0.01, 1.0)
gammas = st.one_of(st.just(GAMMA_RAD), st.floats(0.0, math.radians(60)))


@st.composite
def frames(draw) -> ObjectFrame:
    x, y = draw(st.floats(-1.0, 1.0)), draw(st.floats(-1.0, 1.0))
    assume(math.hypot(x, y) > 0.05)
    return ObjectFrame.at([x, y, draw(st.floats(-0.5, 0.5))], draw(gammas))


def numeric_angular_velocity(frame, phi, theta, r, column):
    """w in B of the parametrized gripper frame (eqs 7.10-7.12) per unit rate of phi (0) or theta (1)."""
    d = np.zeros(2)
    d[column] = H
    R_plus = gripper_pose(frame, phi + d[0], theta + d[1], r)[:3, :3]
    R_minus = gripper_pose(frame, phi - d[0], theta - d[1], r)[:3, :3]
    return Rotation.from_matrix(R_plus @ R_minus.T).as_rotvec() / (2 * H)


def l2x(frame, phi, theta):
    """|O_z_B x O_z_G|: zero where the gripper points straight down or up."""
    z_G = -sphere_point(phi, theta, 1.0)
    return np.linalg.norm(np.cross([-math.sin(frame.gamma_rad), 0.0, math.cos(frame.gamma_rad)], z_G))


def test_object_rotation_is_eq_7_6_and_alpha_is_eq_7_7():
    frame = ObjectFrame.at([0.4, -0.3, 0.1])
    ca, sa = 0.4 / 0.5, -0.3 / 0.5                                       # eq. (7.7)
    cg, sg = math.cos(GAMMA_RAD), math.sin(GAMMA_RAD)
    printed = np.array([[cg * ca, -sa, sg * ca], [cg * sa, ca, sg * sa], [-sg, 0.0, cg]])  # eq. (7.6)
    np.testing.assert_allclose(frame.R_base_object, printed, atol=1e-15)
    np.testing.assert_allclose(frame.T_base_object[:3, 3], [0.4, -0.3, 0.1])
    # O's x axis lies in the vertical plane through B's z axis and the object point (sec. 7.2).
    assert abs(np.dot(np.cross([0, 0, 1], [0.4, -0.3, 0.1]), frame.R_base_object[:, 0])) < 1e-15


def test_object_point_on_the_base_axis_is_refused():
    with pytest.raises(AssistedInputError, match="z axis"):
        ObjectFrame.at([0.001, 0.0, 0.2])


@settings(max_examples=200, deadline=None)
@given(frames(), phis, thetas, radii)
def test_coordinates_invert_eq_7_3(frame, phi, theta, r):
    phi2, theta2, r2 = frame.coordinates(frame.position_base(phi, theta, r))
    assert abs(r2 - r) < 1e-12 and abs(theta2 - theta) < 1e-7
    assert abs(math.remainder(phi2 - phi, 2 * math.pi)) < 1e-7


@settings(max_examples=200, deadline=None)
@given(frames(), phis, thetas, radii)
def test_linear_jacobian_eq_7_9_matches_numerical_differentiation(frame, phi, theta, r):
    J = linear_jacobian(frame, phi, theta, r)
    q = np.array([phi, theta, r])
    numeric = np.column_stack([(frame.position_base(*(q + H * e)) - frame.position_base(*(q - H * e))) / (2 * H)
                               for e in np.eye(3)])
    np.testing.assert_allclose(J, numeric, atol=1e-8)
    # ... and the printed 7.9 is the product of 7.6 and 7.4 (eq. 7.8)
    sp, cp, st_, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    J_O = np.array([[-r * sp * st_, r * cp * ct, cp * st_], [r * cp * st_, r * sp * ct, sp * st_], [0, -r * st_, ct]])
    np.testing.assert_allclose(J, frame.R_base_object @ J_O, atol=1e-14)


@settings(max_examples=200, deadline=None)
@given(frames(), phis, thetas, radii)
def test_angular_jacobian_matches_numerical_differentiation(frame, phi, theta, r):
    """The controller's J_w is the rate of the parametrized gripper frame without its roll: it equals
    the numerical angular velocity of eqs (7.10)-(7.12) minus its component along z_G (the roll that
    keeps x_G horizontal, which the direction mode does not control), and turns z_G exactly as
    the parametrization does."""
    assume(l2x(frame, phi, theta) > 0.05)  # away from the x_G singularity (z_G vertical)
    J_w = angular_jacobian(frame, phi, theta)
    z_G = gripper_pose(frame, phi, theta, r)[:3, 2]
    for column in (0, 1):
        w_numeric = numeric_angular_velocity(frame, phi, theta, r, column)
        np.testing.assert_allclose(J_w[:, column], w_numeric - np.dot(w_numeric, z_G) * z_G, atol=1e-7)
        d = np.zeros(3)
        d[column] = H
        dz_numeric = (gripper_pose(frame, *(np.array([phi, theta, r]) + d))[:3, 2]
                      - gripper_pose(frame, *(np.array([phi, theta, r]) - d))[:3, 2]) / (2 * H)
        np.testing.assert_allclose(np.cross(J_w[:, column], z_G), dz_numeric, atol=1e-7)
        assert abs(np.dot(J_w[:, column], z_G)) < 1e-12  # no roll
    np.testing.assert_array_equal(J_w[:, 2], 0.0)     # r' does not turn the gripper (eq. 7.17)


@settings(max_examples=200, deadline=None)
@given(frames(), phis, thetas, radii)
def test_direction_twist_is_a_rotation_about_the_object_point(frame, phi, theta, r):
    """With r' = 0 the twist moves G rigidly about the sphere's centre: v = w x (p - o)."""
    J = jacobian(frame, phi, theta, r)
    p = frame.position_base(phi, theta, r)
    for column in (0, 1):
        np.testing.assert_allclose(J[:3, column], np.cross(J[3:, column], p - frame.origin_base_m), atol=1e-14)
    # r' moves G straight out along -z_G, i.e. away from the centre
    np.testing.assert_allclose(J[:3, 2], (p - frame.origin_base_m) / r, atol=1e-14)


@settings(max_examples=100, deadline=None)
@given(frames(), phis, thetas)
def test_gripper_axes_are_eqs_7_10_to_7_12(frame, phi, theta):
    """The printed closed forms of 7.11 and 7.12 are the cross products the text defines them by."""
    assume(l2x(frame, phi, theta) > 0.05)
    R = gripper_axes_object(phi, theta, frame.gamma_rad)
    z_B_in_O = frame.R_base_object[2]                       # "the transpose of the third row" of 7.6
    x = np.cross(z_B_in_O, R[:, 2])
    np.testing.assert_allclose(R[:, 0], x / np.linalg.norm(x), atol=1e-12)
    np.testing.assert_allclose(R[:, 1], np.cross(R[:, 2], R[:, 0]), atol=1e-12)
    np.testing.assert_allclose(R[:, 2], -sphere_point(phi, theta, 1.0), atol=1e-15)  # points at the centre
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0


def test_gripper_axes_undefined_top_down():
    with pytest.raises(AssistedInputError, match="undefined"):
        gripper_axes_object(math.pi, GAMMA_RAD, GAMMA_RAD)  # G straight above the point, z_G = -B_z


@settings(max_examples=100, deadline=None)
@given(frames(), phis, thetas)
def test_printed_angular_jacobian_7_17_where_it_agrees_and_where_not(frame, phi, theta):
    """Eqs (7.13)-(7.17) as printed never roll the gripper, but keep it pointing at the centre only in
    special cases; this pins down the difference the module docstring of sphere.py reports."""
    assume(l2x(frame, phi, theta) > 0.05 and abs(math.sin(theta - frame.gamma_rad)) > 0.05)
    printed, exact = angular_jacobian_printed(frame, phi, theta), angular_jacobian(frame, phi, theta)
    z_G = gripper_pose(frame, phi, theta, 0.1)[:3, 2]
    assert np.all(np.abs(z_G @ printed) < 1e-12)  # no roll either
    # both columns of the exact form lie across z_G with lengths sin(theta) and 1; printed: 1 and 1
    np.testing.assert_allclose(np.linalg.norm(printed[:, :2], axis=0), [1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(exact[:, :2], axis=0), [math.sin(theta), 1.0], atol=1e-12)
    # On the meridian phi = 180 deg (top-down to the side grasp) the printed pitch column is the exact
    # one between top-down and the side (theta > gamma) and reversed beyond top-down (theta < gamma),
    # where x_G of eq. (7.11) flips.
    np.testing.assert_allclose(angular_jacobian_printed(frame, math.pi, theta)[:, 1],
                               math.copysign(1.0, theta - frame.gamma_rad) * exact_at_meridian(frame, theta),
                               atol=1e-12)
    gamma0 = ObjectFrame.at(frame.origin_base_m, 0.0)
    np.testing.assert_allclose(angular_jacobian_printed(gamma0, phi, theta) * [math.sin(theta), 1.0, 1.0],
                               angular_jacobian(gamma0, phi, theta), atol=1e-12)


def exact_at_meridian(frame, theta):
    return angular_jacobian(frame, math.pi, theta)[:, 1]


def test_printed_yaw_turns_twice_too_fast_at_the_top_down_pre_grasp():
    frame = ObjectFrame.at([0.5, 0.2, 0.05])
    theta = GAMMA_RAD + 1e-3  # just beside top-down, where 7.11 is defined
    ratio = np.linalg.norm(angular_jacobian_printed(frame, math.pi, theta)[:, 0]) / \
        np.linalg.norm(angular_jacobian(frame, math.pi, theta)[:, 0])
    assert ratio == pytest.approx(1 / math.sin(theta), rel=1e-9) and ratio == pytest.approx(2.0, rel=2e-3)


def test_functions_broadcast_over_many_points():
    rng = np.random.default_rng(7)
    frame = ObjectFrame.at([0.45, -0.25, 0.02])
    phi, theta, r = rng.uniform(-np.pi, np.pi, 500), rng.uniform(0.1, np.pi - 0.1, 500), rng.uniform(0.02, 0.5, 500)
    J = jacobian(frame, phi, theta, r)
    T = gripper_pose(frame, phi, theta, r)
    assert J.shape == (500, 6, 3) and T.shape == (500, 4, 4)
    for i in rng.choice(500, 20, replace=False):
        np.testing.assert_allclose(J[i], jacobian(frame, phi[i], theta[i], r[i]), rtol=0, atol=1e-15)
        np.testing.assert_allclose(T[i], gripper_pose(frame, phi[i], theta[i], r[i]), rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(T[:, :3, 3] - frame.origin_base_m, axis=1), r, atol=1e-15)

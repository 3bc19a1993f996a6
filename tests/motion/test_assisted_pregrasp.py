"""Pre-grasp mode (sec. 7.2): de-projection, the "points above" test, top-down or side pre-grasp pose."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.core.arm import PREGRASP_DISTANCE_M
from services.motion.assisted import (AssistedInputError, ObjectFrame, deproject_pixel, points_above, pregrasp_pose,
                                      pregrasp_target)
from services.motion.assisted.params import (ABOVE_MARGIN_M, ABOVE_MIN_POINTS, ABOVE_RADIUS_M, GAMMA_RAD)

K = np.array([[615.0, 0.0, 320.0], [0.0, 615.0, 240.0], [0.0, 0.0, 1.0]])
W, H = 640, 480
CAM_HEIGHT_M = 0.6
# Camera 0.6 m above the table (z = 0), looking straight down: C's x along B's x, C's y along -B's y.
T_BASE_CAM = np.eye(4)
T_BASE_CAM[:3, :3] = np.diag([1.0, -1.0, -1.0])
T_BASE_CAM[:3, 3] = [0.5, 0.0, CAM_HEIGHT_M]
BOX_TOP_M = 0.1
BOX_XY_M = ((0.45, 0.55), (-0.05, 0.05))


def project(p_base, T_base_cam=T_BASE_CAM):
    p_C = T_base_cam[:3, :3].T @ (np.asarray(p_base) - T_base_cam[:3, 3])
    return K[0, 0] * p_C[0] / p_C[2] + K[0, 2], K[1, 1] * p_C[1] / p_C[2] + K[1, 2]


def scene_depth(box=True) -> np.ndarray:
    """The table, and a 10 x 10 x 10 cm box seen from above (its top face)."""
    depth = np.full((H, W), CAM_HEIGHT_M)
    if box:
        v, u = np.mgrid[0:H, 0:W]
        z = CAM_HEIGHT_M - BOX_TOP_M
        x_B = 0.5 + (u - K[0, 2]) * z / K[0, 0]
        y_B = -(v - K[1, 2]) * z / K[1, 1]
        (x0, x1), (y0, y1) = BOX_XY_M
        depth[(x_B >= x0) & (x_B <= x1) & (y_B >= y0) & (y_B <= y1)] = z
    return depth


def test_deproject_inverts_the_projection_for_any_camera_pose():
    rng = np.random.default_rng(3)
    depth = np.full((H, W), 0.7)
    for _ in range(20):
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        T[:3, 3] = rng.uniform(-0.5, 0.5, 3)
        u, v = rng.uniform(0, W - 1), rng.uniform(0, H - 1)
        p = deproject_pixel(u, v, depth, K, T)
        assert project(p, T) == pytest.approx((u, v), abs=1e-9)
        assert (T[:3, :3].T @ (p - T[:3, 3]))[2] == pytest.approx(0.7)  # z-depth, not range


def test_missing_depth_takes_the_window_median_or_is_refused():
    depth = np.full((H, W), 0.5)
    depth[200, 300] = 0.0
    depth[199, 299] = np.nan
    assert deproject_pixel(300, 200, depth, K, T_BASE_CAM)[2] == pytest.approx(CAM_HEIGHT_M - 0.5)
    depth[195:206, 295:306] = 0.0
    with pytest.raises(AssistedInputError, match="no depth"):
        deproject_pixel(300, 200, depth, K, T_BASE_CAM)


@pytest.mark.parametrize("u, v", [(-1.0, 10.0), (10.0, 480.0), (math.nan, 3.0), ("1", 2.0)])
def test_pixel_outside_the_image_is_refused(u, v):
    with pytest.raises(AssistedInputError, match="pixel"):
        deproject_pixel(u, v, scene_depth(False), K, T_BASE_CAM)


def test_points_above_is_a_cylinder_over_the_point():
    p = np.array([0.5, 0.0, 0.0])
    r, m = ABOVE_RADIUS_M, ABOVE_MARGIN_M
    cloud = np.array([
        [0.5, 0.0, m + 1e-3],            # straight above: yes
        [0.5 + r - 1e-3, 0.0, 0.3],       # just inside the radius: yes
        [0.5, r - 1e-3, 2 * m],           # inside along y: yes
        [0.5 + r + 1e-3, 0.0, 0.3],       # just outside the radius: no
        [0.5, 0.0, m - 1e-3],             # not high enough: no
        [0.5, 0.0, -0.2],                 # below: no
    ])
    np.testing.assert_array_equal(points_above(p, cloud), [True, True, True, False, False, False])
    assert r == pytest.approx(0.0525)     # open 2F-85: 42.5 mm half stroke + 10 mm finger


def test_top_of_the_box_is_taken_top_down():
    target = pregrasp_target(*project([0.5, 0.0, BOX_TOP_M]), scene_depth(), K, T_BASE_CAM)
    assert target.approach == "top-down" and target.n_points_above == 0
    np.testing.assert_allclose(target.point_base_m, [0.5, 0.0, BOX_TOP_M], atol=1e-12)
    T = target.T_base_pregrasp
    np.testing.assert_allclose(T[:3, 3], [0.5, 0.0, BOX_TOP_M + PREGRASP_DISTANCE_M], atol=1e-12)
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1])       # approach straight down
    np.testing.assert_allclose(T[:3, 0], [0, 1, 0])        # x_G = O_y: across the plane base-object


def test_a_point_with_the_box_above_it_is_taken_from_the_side():
    point = [0.5, 0.08, 0.0]                                # on the table, 3 cm beside the box
    target = pregrasp_target(*project(point), scene_depth(), K, T_BASE_CAM)
    assert target.approach == "side" and target.n_points_above >= ABOVE_MIN_POINTS
    T = target.T_base_pregrasp
    radial = np.array([0.5, 0.08, 0.0]) / math.hypot(0.5, 0.08)
    np.testing.assert_allclose(T[:3, 2], radial, atol=1e-12)          # horizontal, from the arm's side
    np.testing.assert_allclose(T[:3, 1], [0, 0, 1], atol=1e-12)       # y_G up (camera on top)
    np.testing.assert_allclose(T[:3, 3], target.point_base_m - PREGRASP_DISTANCE_M * radial, atol=1e-12)
    # the same point with the box masked out (an object segmentation exists) or gone: top-down
    mask = scene_depth() == CAM_HEIGHT_M
    assert pregrasp_target(*project(point), scene_depth(), K, T_BASE_CAM, mask=mask).approach == "top-down"
    assert pregrasp_target(*project(point), scene_depth(False), K, T_BASE_CAM).approach == "top-down"


@pytest.mark.parametrize("n, approach", [(ABOVE_MIN_POINTS - 1, "top-down"), (ABOVE_MIN_POINTS, "side")])
def test_a_few_flying_pixels_do_not_make_a_side_grasp(n, approach):
    depth = scene_depth(False)
    u0, v0 = project([0.5, 0.1, 0.0])
    depth[int(v0) - 5, int(u0) + 5:int(u0) + 5 + n] = 0.5     # n pixels 10 cm above, ~5 mm away
    assert pregrasp_target(u0, v0, depth, K, T_BASE_CAM).approach == approach


@pytest.mark.parametrize("approach, theta_rad", [("top-down", GAMMA_RAD), ("side", math.pi / 2 + GAMMA_RAD)])
def test_pregrasp_poses_lie_on_the_virtual_sphere(approach, theta_rad):
    point = np.array([0.35, -0.4, 0.07])
    frame = ObjectFrame.at(point)
    T = pregrasp_pose(point, approach)
    phi, theta, r = frame.coordinates(T[:3, 3])
    assert r == pytest.approx(PREGRASP_DISTANCE_M) and theta == pytest.approx(theta_rad)
    assert abs(math.remainder(phi - math.pi, 2 * math.pi)) < 1e-9
    np.testing.assert_allclose(T[:3, 2], (point - T[:3, 3]) / r, atol=1e-12)       # points at the centre
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(T[:3, 0], frame.R_base_object[:, 1], atol=1e-15)  # x_G = O_y


def test_bad_camera_inputs_are_refused():
    with pytest.raises(AssistedInputError, match="K_px"):
        pregrasp_target(1, 1, scene_depth(False), np.eye(2), T_BASE_CAM)
    with pytest.raises(AssistedInputError, match="T_base_cam"):
        pregrasp_target(1, 1, scene_depth(False), K, np.full((4, 4), np.nan))
    with pytest.raises(AssistedInputError, match="depth_m"):
        pregrasp_target(1, 1, np.zeros(5), K, T_BASE_CAM)
    with pytest.raises(AssistedInputError, match="approach"):
        pregrasp_pose([0.5, 0, 0], "sideways")

"""The one support-plane fit (services/core/support.py): the table under the selected point, not a
larger plane elsewhere; the gravity prior against walls; a tilted table."""
from __future__ import annotations

import math

import numpy as np
import pytest

from services.core.support import CLICK_PLANE_FIT, PlaneFitParams, fit_support_plane, fit_support_under_click

UP = np.array([0.0, 0.0, 1.0])
DISTANCE_M = 0.004


def _patch(centre, size_m, n, normal=UP, noise_m=0.001, seed=0) -> np.ndarray:
    """n points on a square patch around ``centre`` with the given normal, 1 mm of noise."""
    rng = np.random.default_rng(seed)
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    e1 = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    uv = rng.uniform(-size_m / 2, size_m / 2, (n, 2))
    return np.asarray(centre) + uv[:, :1] * e1 + uv[:, 1:] * e2 + rng.normal(0, noise_m, (n, 1)) * normal


def _box_on(table_z: float, xy=(0.0, 0.0), n=400, seed=1) -> np.ndarray:
    """A 4 cm box standing at ``xy`` on a table at ``table_z``: its top and four sides."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-0.02, 0.02, (n, 3))
    face = rng.integers(0, 3, n)
    p[face == 0, 2] = 0.02
    p[face == 1, 0] = np.sign(p[face == 1, 0]) * 0.02
    p[face == 2, 1] = np.sign(p[face == 2, 1]) * 0.02
    return p + (xy[0], xy[1], table_z + 0.02)


def test_near_a_point_the_table_under_it_is_found_not_a_larger_plane_elsewhere():
    # A small table at z = 0 with a box on it; a floor 0.7 m below, four times as many points.
    table = _patch((0.0, 0.0, 0.0), 0.4, 3000)
    floor = _patch((1.0, 0.0, -0.7), 2.0, 12000, seed=2)
    box = _box_on(0.0)
    points = np.concatenate([table, floor, box])
    click = box[np.argmax(box[:, 2])]
    everything = fit_support_plane(points, distance_m=DISTANCE_M, up=UP)
    assert everything.offset_m == pytest.approx(0.7, abs=0.003)          # the floor is the largest
    near = fit_support_plane(points, distance_m=DISTANCE_M, up=UP, near_point=click, near_radius_m=0.3)
    assert near.normal @ UP > 0.999 and near.offset_m == pytest.approx(0.0, abs=0.003)
    assert np.median(near.height_m(box)) > 0.01                           # the box stands on it


def test_near_a_point_a_larger_lower_plane_in_reach_is_not_its_support():
    # A table at z = 0 beside a bench 15 cm lower with twice its points, both within the search
    # radius: the largest plane under the box is the bench; the box stands on the table.
    table = _patch((0.0, 0.0, 0.0), 0.3, 3000)
    bench = _patch((0.0, 0.45, -0.15), 0.6, 6000, seed=5)
    box = _box_on(0.0)
    points = np.concatenate([table, bench, box])
    click = box[np.argmax(box[:, 2])]
    plane = fit_support_plane(points, distance_m=DISTANCE_M, up=UP, near_point=click, near_radius_m=0.6,
                              params=CLICK_PLANE_FIT)
    assert plane.normal @ UP > 0.999 and plane.offset_m == pytest.approx(0.0, abs=0.003)


def test_a_click_on_a_large_box_top_finds_the_table_and_one_on_the_bare_table_finds_it_too():
    table = _patch((0.0, 0.0, 0.0), 0.5, 5000)
    top = _patch((0.0, 0.0, 0.12), 0.2, 1200, seed=6)        # a 20 cm box's top, 12 cm over the table
    points = np.concatenate([table, top])
    on_top = fit_support_plane(points, distance_m=DISTANCE_M, up=UP, near_point=(0.0, 0.0, 0.12),
                               params=CLICK_PLANE_FIT)
    assert on_top.offset_m == pytest.approx(0.0, abs=0.003)
    bare = fit_support_plane(points, distance_m=DISTANCE_M, up=UP, near_point=(0.2, 0.2, 0.0), params=CLICK_PLANE_FIT)
    assert bare.offset_m == pytest.approx(0.0, abs=0.003)


def test_the_click_fit_takes_its_prior_from_a_known_camera_pose_only():
    # In a camera 0.6 m over the table looking straight down; a wall beside with more points.
    R_base_cam = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    T_base_cam = np.eye(4)
    T_base_cam[:3, :3], T_base_cam[:3, 3] = R_base_cam, (0.0, 0.0, 0.6)
    table = _patch((0.0, 0.0, 0.0), 0.4, 3000)
    box = _box_on(0.0)
    click = box[np.argmax(box[:, 2])]
    to_cam = lambda p: (np.asarray(p) - T_base_cam[:3, 3]) @ R_base_cam
    points_cam = to_cam(np.concatenate([table, box]))
    for pose in (T_base_cam, None, np.eye(4)):              # known, none, a placeholder identity
        plane = fit_support_under_click(points_cam, to_cam(click), distance_m=DISTANCE_M, T_base_cam=pose)
        np.testing.assert_allclose(R_base_cam @ plane.normal, UP, atol=0.01)
        assert plane.offset_m == pytest.approx(0.6, abs=0.003)


def test_a_larger_plane_above_the_point_is_no_support():
    # A shelf 30 cm over the table, larger than it: given the point, the table is found.
    table = _patch((0.0, 0.0, 0.0), 0.4, 3000)
    shelf = _patch((0.0, 0.0, 0.3), 0.6, 8000, seed=3)
    box = _box_on(0.0)
    points = np.concatenate([table, shelf, box])
    assert fit_support_plane(points, distance_m=DISTANCE_M, up=UP).offset_m == pytest.approx(-0.3, abs=0.003)
    plane = fit_support_plane(points, distance_m=DISTANCE_M, up=UP, near_point=box.mean(axis=0))
    assert plane.offset_m == pytest.approx(0.0, abs=0.003)


def test_the_gravity_prior_rejects_a_wall():
    # A wall behind the table, twice its points: without the prior the wall is the largest plane.
    table = _patch((0.0, 0.0, 0.0), 0.4, 3000)
    wall = _patch((0.25, 0.0, 0.3), 0.6, 6000, normal=(-1.0, 0.0, 0.0), seed=4)
    points = np.concatenate([table, wall])
    without = fit_support_plane(points, distance_m=DISTANCE_M)
    assert abs(without.normal[0]) > 0.999
    plane = fit_support_plane(points, distance_m=DISTANCE_M, up=UP)
    assert plane.normal @ UP > 0.999 and plane.offset_m == pytest.approx(0.0, abs=0.003)
    # In a camera frame looking down the base's -z: the up direction is base z expressed in C.
    R_base_cam = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    T_base_cam = np.eye(4)
    T_base_cam[:3, :3], T_base_cam[:3, 3] = R_base_cam, (0.0, 0.0, 0.6)
    points_cam = (points - T_base_cam[:3, 3]) @ R_base_cam
    in_cam = fit_support_plane(points_cam, distance_m=DISTANCE_M, up=T_base_cam[2, :3])
    np.testing.assert_allclose(R_base_cam @ in_cam.normal, UP, atol=0.01)
    assert in_cam.offset_m == pytest.approx(0.6, abs=0.003)               # the camera 0.6 m above it


def test_without_a_prior_the_normal_faces_the_camera():
    table_cam = _patch((0.0, 0.0, 0.5), 0.5, 3000, normal=(0.0, 0.0, -1.0))   # seen from the origin
    plane = fit_support_plane(table_cam, distance_m=DISTANCE_M)
    assert plane.normal[2] < -0.999 and plane.offset_m == pytest.approx(0.5, abs=0.003)


@pytest.mark.parametrize("tilt_deg, found", [(12.0, True), (35.0, False)])
def test_a_tilted_table_is_found_within_the_tilt_limit(tilt_deg, found):
    t = math.radians(tilt_deg)
    normal = np.array([math.sin(t), 0.0, math.cos(t)])
    table = _patch((0.0, 0.0, 0.0), 0.4, 4000, normal=normal)
    plane = fit_support_plane(table, distance_m=DISTANCE_M, up=UP)
    if not found:
        assert plane is None
        assert fit_support_plane(table, distance_m=DISTANCE_M, up=UP,
                                 params=PlaneFitParams(max_tilt_deg=40.0)) is not None
        return
    assert plane.normal @ normal > 0.9999
    assert plane.inlier_fraction > 0.9


def test_too_few_points_or_a_bad_setting_give_no_plane_or_a_clear_error():
    table = _patch((0.0, 0.0, 0.0), 0.4, 3000)
    assert fit_support_plane(table[:50], distance_m=DISTANCE_M, up=UP) is None
    far = fit_support_plane(table, distance_m=DISTANCE_M, up=UP, near_point=(5.0, 0, 0), near_radius_m=0.2)
    assert far is None
    with pytest.raises(ValueError, match="distance_m"):
        fit_support_plane(table, distance_m=0.0)
    with pytest.raises(ValueError, match="max_tilt_deg"):
        PlaneFitParams(max_tilt_deg=120.0)
    with pytest.raises(ValueError, match="ransac_iterations"):
        PlaneFitParams(ransac_iterations=0)
    with pytest.raises(ValueError, match="support_share"):
        PlaneFitParams(support_share=0.0)

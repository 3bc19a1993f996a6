"""Grasp pose filtering (sec. 5.2, Algorithm 5.1): Tables 5.1/5.2, eq. (5.4), workspace limits, best per category."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.core.arm import ArmDescription, WorkspaceBox
from services.detect.detector import GraspCandidate
from services.detect.filtering import (CATEGORY_LABELS, MAIN_CATEGORIES_THETA_DEG, MAIN_CATEGORIES_Z,
                                       SUB_CATEGORIES_PHI_DEG, SUB_CATEGORIES_YX, FilterConfig,
                                       camera_in_base, categorize, direction_vectors, filter_grasps,
                                       filter_grasps_without_base, grasps_to_base)


def spherical(theta_deg: float, phi_deg: float) -> np.ndarray:
    """Eqs. (5.1)-(5.3) with r = 1."""
    t, p = math.radians(theta_deg), math.radians(phi_deg)
    return np.array([math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t)])


def labels(directions) -> list[str]:
    main, sub = categorize(np.asarray(directions, float))
    return [m if s is None else f"{m}-{s}" for m, s in zip(main, sub)]


def test_table_5_2_is_table_5_1_through_eqs_5_1_to_5_3():
    for (name_t, lo, hi), (name_z, z_from, z_to) in zip(MAIN_CATEGORIES_THETA_DEG, MAIN_CATEGORIES_Z):
        assert name_t == name_z
        assert z_from == pytest.approx(math.cos(math.radians(lo)), abs=5e-4)
        assert z_to == pytest.approx(math.cos(math.radians(hi)), abs=5e-4)
    for (name_p, lo, hi), (name_r, r_lo, r_hi) in zip(SUB_CATEGORIES_PHI_DEG, SUB_CATEGORIES_YX):
        assert name_p == name_r
        for phi, ratio in ((lo, r_lo), (hi, r_hi)):
            if abs(phi) == 90:
                assert ratio == math.copysign(math.inf, phi)
            else:
                assert ratio == pytest.approx(math.tan(math.radians(phi)), abs=5e-4)
    assert len(CATEGORY_LABELS) == 2 + 3 * 5   # top-down, bottom-up, and 5 sub-categories of 3 main ones


@pytest.mark.parametrize("theta, phi, expected", [
    (180, 0, "top-down"), (172, 60, "top-down"), (165, 0, "angled-down-III"),
    (135, -80, "angled-down-I"), (135, -40, "angled-down-II"), (135, 10, "angled-down-III"),
    (135, 40, "angled-down-IV"), (135, 80, "angled-down-V"), (90, 0, "side-III"), (85, 45, "side-IV"),
    (95, -45, "side-II"), (90, 90, "side-V"), (90, -90, "side-I"), (45, 0, "angled-up-III"),
    (60, 70, "angled-up-V"), (5, 30, "bottom-up"), (0, 0, "bottom-up"),
])
def test_known_approach_vectors_get_their_table_categories(theta, phi, expected):
    assert labels([spherical(theta, phi)]) == [expected]


def test_table_5_2_boundaries_as_printed():
    # z_d: top-down includes -0.985, side includes 0.174 and excludes -0.174, bottom-up excludes 0.985.
    def at(z, ratio=0.0):
        s = math.sqrt(1 - z * z)
        return np.array([s / math.sqrt(1 + ratio ** 2), s * ratio / math.sqrt(1 + ratio ** 2), z])

    assert labels([at(-0.985), at(-0.984), at(0.174), at(-0.174), at(0.985), at(0.9851)]) == [
        "top-down", "angled-down-III", "side-III", "angled-down-III", "angled-up-III", "bottom-up"]
    # y_d / x_d: [-1.376, -0.325) is II, [0.325, 1.376) is IV.
    assert labels([at(0.0, -1.376), at(0.0, -0.325), at(0.0, 0.3249), at(0.0, 0.325), at(0.0, 1.376)]) == [
        "side-II", "side-III", "side-III", "side-IV", "side-V"]


def test_directions_back_towards_the_base_have_no_sub_category():
    main, sub = categorize(np.array([spherical(90, 180), spherical(135, 150), spherical(178, 170)]))
    assert list(main) == ["side", "angled-down", "top-down"]
    assert list(sub) == [None, None, None]    # x_d < 0: outside Table 5.1's azimuth range


def test_eq_5_4_composes_gripper_camera_and_grasp_and_eq_5_5_takes_the_z_column():
    rng = np.random.default_rng(0)

    def pose():
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        T[:3, 3] = rng.uniform(-1, 1, 3)
        return T

    T_base_gripper, T_gripper_cam, T_cam_grasp = pose(), pose(), np.stack([pose(), pose()])
    T_base_cam = camera_in_base(T_base_gripper, T_gripper_cam)
    T_base_grasp = grasps_to_base(T_cam_grasp, T_base_cam)
    for k in range(2):
        np.testing.assert_allclose(T_base_grasp[k], T_base_gripper @ T_gripper_cam @ T_cam_grasp[k], atol=1e-12)
        np.testing.assert_allclose(direction_vectors(T_base_grasp)[k], T_base_grasp[k][:3, 2])


def _candidate(T_cam_gripper: np.ndarray, score: float) -> GraspCandidate:
    return GraspCandidate(T_cam_gripper=T_cam_gripper, width_m=0.05, contact_width_m=0.042, score=score,
                          contacts_cam=np.zeros((2, 3)))


def _pose(approach_base: np.ndarray, position_base: np.ndarray) -> np.ndarray:
    """A gripper pose in B with the given approach (z_G) and position."""
    z = approach_base / np.linalg.norm(approach_base)
    x = np.cross(z, [0.0, 0.0, 1.0]) if abs(z[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = position_base
    return T


@pytest.fixture
def T_base_cam() -> np.ndarray:
    """A camera looking down at the table from 0.4 m, as the hand camera does."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("x", 180, degrees=True).as_matrix()
    T[:3, 3] = (0.5, 0.0, 0.4)
    return T


def test_best_per_category_by_score_within_the_workspace(T_base_cam):
    inside, outside = np.array([0.5, 0.0, 0.1]), np.array([0.95, 0.0, 0.1])
    base_poses = [
        (_pose(np.array([0, 0, -1.0]), inside), 0.3),          # top-down
        (_pose(np.array([0.01, 0, -1.0]), inside), 0.6),       # top-down, better
        (_pose(np.array([0, 0, -1.0]), outside), 0.9),         # top-down, best but unreachable (x > 0.9)
        (_pose(spherical(135, 0), inside), 0.4),               # angled-down-III
        (_pose(spherical(90, 80), inside), 0.2),               # side-V
        (_pose(spherical(90, 180), inside), 0.99),             # side, towards the base: uncategorized
    ]
    T_cam_base = np.linalg.inv(T_base_cam)
    candidates = [_candidate(T_cam_base @ T, s) for T, s in base_poses]
    result = filter_grasps(candidates, T_base_cam)
    assert [(g.category, g.score) for g in result.best] == [("top-down", 0.6), ("angled-down-III", 0.4),
                                                             ("side-V", 0.2)]
    assert result.outside_workspace == 1 and result.uncategorized == 1
    assert all(g.frame == "base" for g in result.best)
    np.testing.assert_allclose(result.best[0].T_frame_gripper, base_poses[1][0], atol=1e-12)


def test_per_category_workspace_limits_and_min_score(T_base_cam):
    p = np.array([0.5, 0.3, 0.1])
    T_cam_base = np.linalg.inv(T_base_cam)
    candidates = [_candidate(T_cam_base @ _pose(np.array([0, 0, -1.0]), p), 0.5),
                  _candidate(T_cam_base @ _pose(spherical(135, 0), p), 0.05)]
    narrow = FilterConfig(per_category={"top-down": WorkspaceBox(lo_m=(0.1, -0.2, 0.0), hi_m=(0.9, 0.2, 0.7))})
    result = filter_grasps(candidates, T_base_cam, narrow)
    assert [g.category for g in result.best] == ["angled-down-III"] and result.outside_workspace == 1
    picky = FilterConfig(min_score=0.1)
    assert [g.category for g in filter_grasps(candidates, T_base_cam, picky).best] == ["top-down"]
    # The reach limit: inside the box, beyond the arm's 0.902 m.
    far = _candidate(T_cam_base @ _pose(np.array([0, 0, -1.0]), np.array([0.85, 0.5, 0.1])), 0.5)
    assert filter_grasps([far], T_base_cam).best == []
    # The limits are the arm description's: another arm, another workspace.
    near = _candidate(T_cam_base @ _pose(np.array([0, 0, -1.0]), np.array([0.5, 0.0, 0.1])), 0.5)
    assert len(filter_grasps([near], T_base_cam).best) == 1
    short = ArmDescription(reach_m=0.45)
    assert filter_grasps([near], T_base_cam, arm=short).best == []
    small = ArmDescription(workspace=WorkspaceBox(lo_m=(0.1, -0.55, 0.15), hi_m=(0.9, 0.55, 0.7)))
    assert filter_grasps([near], T_base_cam, arm=small).best == []


def test_without_a_base_frame_main_categories_come_from_the_support_normal():
    up_cam = np.array([0.0, -1.0, 0.0])            # camera y is down: up is -y_C
    T_down = _pose(np.array([0.0, 1.0, 0.0]), np.zeros(3))
    T_side = _pose(np.array([0.0, 0.0, 1.0]), np.zeros(3))
    result = filter_grasps_without_base([_candidate(T_down, 0.5), _candidate(T_side, 0.7)], up_cam)
    assert [(g.main_category, g.sub_category, g.frame) for g in result.best] == [
        ("side", None, "camera_optical"), ("top-down", None, "camera_optical")]


def test_filter_config_rejects_unknown_categories_and_empty_boxes():
    box = WorkspaceBox(lo_m=(0.1, -0.5, 0.0), hi_m=(0.9, 0.5, 0.7))
    with pytest.raises(ValueError, match="unknown category"):
        FilterConfig(per_category={"sideways": box})
    with pytest.raises(ValueError, match="below hi_m"):
        WorkspaceBox(lo_m=(0.9, -0.5, 0.0), hi_m=(0.1, 0.5, 0.7))
    with pytest.raises(ValueError, match="min_score"):
        FilterConfig(min_score=1.5)
    assert filter_grasps([], np.eye(4)).best == []

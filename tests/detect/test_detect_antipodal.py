"""The antipodal detector (sec. 5.1) on simulated frames, its collision check, and bad input."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from services.core.gripper import GRIPPER
from services.detect.antipodal import AntipodalDetector, NoGraspReason, collision_free
from services.detect.detector import DetectInputError, GraspDetector, square_mask
from services.detect.filtering import filter_grasps
from services.sim.world import TABLE_TOP_Z_M, SimWorld
from tests.detect.detect_scenes import capture, click_center, click_nearest


@pytest.fixture(scope="module")
def world():
    with SimWorld() as w:
        yield w


@pytest.fixture(scope="module")
def detector():
    return AntipodalDetector()


def _rigid(T: np.ndarray) -> bool:
    R = T[:3, :3]
    return np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(R), 1.0) and \
        np.allclose(T[3], [0, 0, 0, 1])


@pytest.mark.parametrize("name, click, seed", [("box_long", click_center, 0), ("bottle", click_center, 1),
                                               ("cup", click_nearest, 2), ("can", click_center, 3)])
def test_grasps_in_several_direction_categories(world, detector, name, click, seed):
    _, frame, ids = capture(world, seed, [name])
    grasps = detector.detect(frame, click(frame, ids, 1))
    assert grasps, f"no grasp for a {name}"
    for g in grasps:
        assert 0.0 <= g.score <= 1.0 and _rigid(g.T_cam_gripper)
        assert g.contact_width_m < g.width_m <= GRIPPER.stroke_m
        assert set(g.terms) == {"antipodality", "contact_area", "balance"}
        assert all(0.0 <= v <= 1.0 for v in g.terms.values())
        assert g.score == pytest.approx(np.prod(list(g.terms.values())))
    scores = [g.score for g in grasps]
    assert scores == sorted(scores, reverse=True)
    best = filter_grasps(grasps, frame.T_base_cam).best
    categories = {g.category for g in best}
    assert len(categories) >= 3, f"{name}: only {sorted(categories)}"
    assert categories & {"top-down", "angled-down-I", "angled-down-II", "angled-down-III", "angled-down-IV",
                         "angled-down-V"}


def test_contacts_lie_on_the_selected_object(world, detector):
    # Every contact is within a few mm of the object's true bounds, and the fingers close across them.
    (state,), frame, ids = capture(world, 4, ["box_tall"])
    grasps = detector.detect(frame, click_center(frame, ids, 1))
    assert grasps
    lo, hi = state.bounds_base
    for g in grasps:
        contacts_base = g.contacts_cam @ frame.T_base_cam[:3, :3].T + frame.T_base_cam[:3, 3]
        assert np.all(contacts_base >= lo - 0.006) and np.all(contacts_base <= hi + 0.006)
        T_base = frame.T_base_cam @ g.T_cam_gripper
        closing_G = (contacts_base - T_base[:3, 3]) @ T_base[:3, :3]
        assert abs(abs(closing_G[1, 0] - closing_G[0, 0]) - g.contact_width_m) < 0.002


@pytest.mark.parametrize("name, reason", [
    ("cell_phone", NoGraspReason.THIN_OBJECT),            # 7-9 mm: stands out of the support, too low
    ("toothbrush", NoGraspReason.THIN_OBJECT),
    ("spoon", NoGraspReason.NOTHING_SELECTED),            # a 3 mm handle: within the support's band
])
def test_no_grasp_for_thin_flat_objects(world, detector, name, reason):
    _, frame, ids = capture(world, 5, [name])
    report = detector.detect_report(frame, click_center(frame, ids, 1))
    assert report.grasps == [] and report.reason == reason
    if reason == NoGraspReason.THIN_OBJECT:
        assert report.object_height_m < 0.02
    assert detector.detect(frame, click_center(frame, ids, 1)) == []


def test_no_grasp_on_the_bare_table(world, detector):
    _, frame, ids = capture(world, 0, ["box_cube"])
    rows, cols = np.nonzero(ids == 0)
    far = np.argmax((rows - 240.0) ** 2 + (cols - 320.0) ** 2 < 1e9)   # first table pixel, far from the box
    report = detector.detect_report(frame, (int(cols[far]), int(rows[far])))
    assert report.grasps == [] and report.reason == NoGraspReason.NOTHING_SELECTED


def test_no_grasp_without_a_support_plane(detector, frame_rgbd):
    # A scene cloud with no plane in it (a blob around the selected point): "no grasp", not an error.
    rng = np.random.default_rng(0)
    px = (320, 240)
    center = frame_rgbd.deproject(*px, float(frame_rgbd.depth_m[240, 320]))
    blob = center + rng.normal(0.0, 0.05, (5000, 3))
    report = detector.detect_report(frame_rgbd, px, scene_points_cam=blob)
    assert report.grasps == [] and report.reason == NoGraspReason.NO_SUPPORT


def test_detection_is_deterministic_and_works_without_a_camera_pose(world, detector):
    _, frame, ids = capture(world, 6, ["box_cube"])
    px = click_center(frame, ids, 1)
    a = detector.detect(frame, px)
    b = detector.detect(replace(frame, T_base_cam=None), px)
    assert a and len(a) == len(b)
    for ga, gb in zip(a, b):
        np.testing.assert_allclose(ga.T_cam_gripper, gb.T_cam_gripper, atol=1e-9)
    assert isinstance(detector, GraspDetector)


def _hits(g, others_cam: np.ndarray, T_base_cam: np.ndarray) -> bool:
    """Ground-truth check at the grasp pose: a point of another object inside a 2F-85 box or between
    the fingers, or a box corner below the table."""
    p_G = (others_cam - g.T_cam_gripper[:3, 3]) @ g.T_cam_gripper[:3, :3]
    for box in GRIPPER.collision_boxes(g.width_m).values():
        corners_base = (T_base_cam @ g.T_cam_gripper @ np.c_[box.corners(), np.ones(8)].T).T
        if box.contains(p_G).any() or corners_base[:, 2].min() < TABLE_TOP_Z_M - 0.002:
            return True
    between = GRIPPER.grasp_region().contains(p_G) & (np.abs(p_G[:, 0]) <= g.width_m / 2)
    return bool(between.any())


def test_returned_grasps_clear_the_table_and_the_neighbours(world, detector):
    states, frame, image_ids = capture(world, 3, ["box_cube", "bottle", "can", "box_long"], placement="random")
    points_cam, ids = frame.points_cam(), image_ids[frame.depth_m > 0]     # every valid pixel's point and id
    checked = 0
    for target in range(1, len(states) + 1):
        if (image_ids == target).sum() < 2000:
            continue                                     # hardly in view
        others = points_cam[(ids > 0) & (ids != target)]
        for g in detector.detect(frame, click_center(frame, image_ids, target)):
            assert not _hits(g, others, frame.T_base_cam)
            checked += 1
    assert checked >= 20


def test_collision_checking_removes_grasps_that_would_hit_a_close_neighbour(world, detector):
    # Two boxes a few cm apart. Detected on a cloud without the neighbour, many grasps would hit it;
    # on the real scene none does, and grasps remain.
    _, frame, image_ids = capture(world, 0, ["box_cube", "box_tall"], placement="random", region_half_m=(0.05, 0.05))
    points_cam, ids = frame.points_cam(), image_ids[frame.depth_m > 0]     # every valid pixel's point and id
    neighbour = points_cam[ids == 2]
    px = click_center(frame, image_ids, 1)
    blind = detector.detect(frame, px, scene_points_cam=points_cam[ids != 2])
    seeing = detector.detect(frame, px)
    assert sum(_hits(g, neighbour, frame.T_base_cam) for g in blind) >= 10
    assert seeing and not any(_hits(g, neighbour, frame.T_base_cam) for g in seeing)


# --- the collision check on its own ------------------------------------------------------------------


def _top_down(x: float, y: float, fingertip_height_m: float) -> np.ndarray:
    """T_table_gripper: approach straight down, closing along the table's x, fingertips at the given height."""
    T = np.eye(4)
    T[:3, :3] = np.column_stack([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    T[:3, 3] = (x, y, fingertip_height_m + GRIPPER.fingertip_z_m)
    return T


def test_collision_check_rejects_fingers_and_palm_on_the_table_or_a_neighbour():
    opening = 0.05
    clear = dict(clearance_m=0.003, gripper=GRIPPER)
    free = _top_down(0.0, 0.0, 0.01)
    assert collision_free(free[None], [opening], np.zeros((0, 3)), **clear).all()
    assert not collision_free(_top_down(0.0, 0.0, 0.001)[None], [opening], np.zeros((0, 3)), **clear).any()

    # A neighbour point inside the +x finger's box, then just outside it.
    finger = GRIPPER.finger_box(+1, opening)
    in_finger_G = finger.center
    beside_G = finger.center + np.array([finger.half_size[0] + 0.004, 0.0, 0.0])
    to_table = lambda p_G: free[:3, :3] @ p_G + free[:3, 3]            # noqa: E731
    assert not collision_free(free[None], [opening], to_table(in_finger_G)[None], **clear).any()
    assert collision_free(free[None], [opening], to_table(beside_G)[None], **clear).all()

    # The palm: a point just behind the palm plane, on the approach axis.
    behind_palm_G = np.array([0.0, 0.0, -GRIPPER.palm_z_m - 0.005])
    assert not collision_free(free[None], [opening], to_table(behind_palm_G)[None], **clear).any()

    # Between the fingers: an obstacle there is fine (it is what is grasped), a neighbour is not.
    between_G = np.array([0.0, 0.0, 0.0])
    assert collision_free(free[None], [opening], to_table(between_G)[None], **clear).all()
    assert not collision_free(free[None], [opening], np.zeros((0, 3)), **clear,
                              between_fingers_table=to_table(between_G)[None]).any()

    # The approach sweep: a point 5 cm behind a fully open finger, beside the housing, is hit on the
    # way in, not at the grasp.
    wide = GRIPPER.stroke_m
    outer = GRIPPER.finger_box(+1, wide)
    behind_finger_G = np.array([outer.hi[0] - 0.002, 0.0, outer.lo[2] - 0.05])
    assert behind_finger_G[0] > GRIPPER.housing_box().hi[0] and behind_finger_G[0] > GRIPPER.forearm_box().hi[0]
    assert collision_free(free[None], [wide], to_table(behind_finger_G)[None], **clear, sweep_m=0.0).all()
    assert not collision_free(free[None], [wide], to_table(behind_finger_G)[None], **clear, sweep_m=0.1).any()


# --- bad input ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def frame_rgbd(world):
    return capture(world, 0, ["box_cube"])[1]


@pytest.mark.parametrize("px, message", [
    ((640, 10), "outside the 640 x 480 image"), ((-1, 10), "outside"), ((10, 480), "outside"),
    ((float("nan"), 10), "finite"), ((float("inf"), 10), "finite"), (("a", 1), "two numbers"),
    ((1, 2, 3), "two numbers"), (None, "two numbers"),
])
def test_bad_pixels_raise_one_clear_error(detector, frame_rgbd, px, message):
    with pytest.raises(DetectInputError, match=message):
        detector.detect(frame_rgbd, px)


def test_no_depth_at_the_pixel_and_bad_frames_raise_the_same_error(detector, frame_rgbd):
    depth = frame_rgbd.depth_m.copy()
    depth[100:140, 100:140] = 0.0
    holed = replace(frame_rgbd, depth_m=depth)
    with pytest.raises(DetectInputError, match="no depth reading"):
        detector.detect(holed, (120, 120))
    depth_nan = frame_rgbd.depth_m.copy()
    depth_nan[5, 5] = np.nan
    with pytest.raises(DetectInputError, match="non-finite"):
        detector.detect(replace(frame_rgbd, depth_m=depth_nan), (320, 240))
    bad_pose = frame_rgbd.T_base_cam.copy()
    bad_pose[0, 0] = np.inf
    with pytest.raises(DetectInputError, match="T_base_cam"):
        detector.detect(replace(frame_rgbd, T_base_cam=bad_pose), (320, 240))
    with pytest.raises(DetectInputError, match=r"\(N, 3\)"):
        detector.detect(frame_rgbd, (320, 240), scene_points_cam=np.zeros((10, 2)))
    with pytest.raises(DetectInputError, match="non-finite"):
        detector.detect(frame_rgbd, (320, 240), scene_points_cam=np.full((10, 3), np.nan))
    with pytest.raises(DetectInputError, match="RGBD"):
        detector.detect(frame_rgbd.depth_m, (320, 240))
    assert issubclass(DetectInputError, ValueError)


def test_square_mask_is_centred_and_clipped():
    mask = square_mask((10, 12), (0, 9), 5)
    assert mask.sum() == 3 * 3 and mask[9, 0] and mask[7, 2] and not mask[6, 0]

"""The one gripper collision test (services/core/collision.py): points inside each box at a pose,
the sweep along the approach, batches against one pose at a time, the lowest point over a plane."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.core import collision
from services.core.collision import (
    BOX_NAMES,
    GripperBoxes,
    any_point_in_boxes,
    count_points_in_boxes,
    gripper_boxes,
    lowest_point_m,
    points_in_boxes,
)
from services.core.gripper import GRIPPER

EPS_M = 1e-4


def _pose(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = rng.uniform(-0.3, 0.3, 3)
    return T


def _to_frame(T: np.ndarray, p_G: np.ndarray) -> np.ndarray:
    return p_G @ T[:3, :3].T + T[:3, 3]


def _reference_counts(T: np.ndarray, points: np.ndarray, opening_m: float | None, sweep_m: float) -> np.ndarray:
    """(B,) per-box counts by the gripper's own Box.contains on every point moved into G."""
    p_G = (points - T[:3, 3]) @ T[:3, :3]
    counts = []
    for name, box in GRIPPER.collision_boxes(opening_m).items():
        lo = np.array(box.lo) - (0.0, 0.0, sweep_m)
        counts.append(int(np.all((p_G >= lo) & (p_G <= box.hi), axis=1).sum()))
    return np.array(counts)


@pytest.mark.parametrize("opening_m", [None, 0.0, 0.031, GRIPPER.stroke_m])
def test_the_boxes_are_the_gripper_geometry(opening_m):
    boxes = gripper_boxes(opening_m)
    assert boxes.names == BOX_NAMES
    for b, box in enumerate(GRIPPER.collision_boxes(opening_m).values()):
        np.testing.assert_allclose(boxes.lo[0, b], box.lo, atol=1e-15)
        np.testing.assert_allclose(boxes.hi[0, b], box.hi, atol=1e-15)
    swept = gripper_boxes(opening_m, sweep_m=0.1)
    np.testing.assert_allclose(swept.lo[..., 2], boxes.lo[..., 2] - 0.1)
    np.testing.assert_array_equal(swept.hi, boxes.hi)


@pytest.mark.parametrize("name", BOX_NAMES)
def test_a_point_just_inside_each_box_is_in_it_and_just_outside_is_not(name):
    T = _pose(3)
    opening = 0.05
    boxes = gripper_boxes(opening)
    b = BOX_NAMES.index(name)
    box = GRIPPER.collision_boxes(opening)[name]
    for axis in range(3):
        for side, face in ((-1, box.lo[axis]), (+1, box.hi[axis])):
            p = box.center.copy()
            p[axis] = face - side * EPS_M
            inside = points_in_boxes(T, _to_frame(T, p[None]), boxes).count_per_box()[0]
            assert inside[b] == 1, (name, axis, side)
            p[axis] = face + side * EPS_M
            outside = _to_frame(T, p[None])
            hits = points_in_boxes(T, outside, boxes).count_per_box()[0]
            assert hits[b] == 0, (name, axis, side)
            # just outside one box is inside none, except where the boxes touch (a finger's palm end
            # lies on the housing's front face, the housing's back face on the forearm's)
            if hits.sum():
                assert (name, axis) in {("housing", 2), ("forearm", 2), ("finger_pos_x", 2), ("finger_neg_x", 2)}


def test_the_sweep_reaches_back_along_the_approach():
    # A point 5 cm behind a fully open finger, beside the housing and the forearm: hit on the way in
    # (swept back 10 cm), not at the grasp, and not when it lies beyond the sweep.
    T = _pose(5)
    outer = GRIPPER.finger_box(+1, GRIPPER.stroke_m)
    behind = np.array([outer.hi[0] - 0.002, 0.0, outer.lo[2] - 0.05])
    assert behind[0] > GRIPPER.housing_box().hi[0] and behind[0] > GRIPPER.forearm_box().hi[0]
    p = _to_frame(T, behind[None])
    assert not any_point_in_boxes(T, p, gripper_boxes(None))[0]
    assert any_point_in_boxes(T, p, gripper_boxes(None, sweep_m=0.1))[0]
    assert not any_point_in_boxes(T, p, gripper_boxes(None, sweep_m=0.049))[0]
    hits = points_in_boxes(T, p, gripper_boxes(None, sweep_m=0.1))
    assert hits.count_per_box()[0].tolist() == [1, 0, 0, 0]


def test_a_batch_equals_one_pose_at_a_time_and_the_gripper_boxes():
    rng = np.random.default_rng(0)
    n_poses = 150
    T = np.stack([_pose(s) for s in range(n_poses)])
    openings = rng.uniform(0.0, GRIPPER.stroke_m, n_poses)
    points = rng.uniform(-0.45, 0.45, (4000, 3))
    assert n_poses * len(points) > collision.KD_TREE_MIN_PAIRS   # the batch goes through the KD-tree ...
    boxes = gripper_boxes(openings, sweep_m=0.02)
    batch = points_in_boxes(T, points, boxes)
    per_box = batch.count_per_box()
    assert per_box.sum() > 200                                   # the test has hits to compare
    any_batch = any_point_in_boxes(T, points, boxes)
    for k in range(n_poses):                                     # ... one pose at a time does not
        one = points_in_boxes(T[k], points, boxes.take([k]))
        np.testing.assert_array_equal(one.count_per_box()[0], per_box[k])
        np.testing.assert_array_equal(one.points_of(0), batch.points_of(k))
        np.testing.assert_array_equal(per_box[k], _reference_counts(T[k], points, openings[k], 0.02))
        assert count_points_in_boxes(T[k], points, boxes.take([k]))[0] == len(one.points_of(0))
    np.testing.assert_array_equal(any_batch, per_box.sum(1) > 0)
    np.testing.assert_array_equal(batch.count(), [len(batch.points_of(k)) for k in range(n_poses)])


def test_boxes_of_a_different_size_per_pose_are_covered_whole():
    # A closing region as wide as each pose's opening: the narrow first pose must not set the
    # search pieces of the wide ones.
    T = np.tile(np.eye(4), (400, 1, 1))
    region = GRIPPER.grasp_region()
    width = np.linspace(0.005, GRIPPER.stroke_m, len(T))
    lo = np.tile(np.array(region.lo, float), (len(T), 1, 1))
    hi = np.tile(np.array(region.hi, float), (len(T), 1, 1))
    lo[:, 0, 0], hi[:, 0, 0] = -width / 2, width / 2
    boxes = GripperBoxes(lo, hi, ("closing_region",))
    points = np.column_stack([np.linspace(-0.045, 0.045, 901), np.zeros(901), np.zeros(901)])
    assert len(T) * len(points) > collision.KD_TREE_MIN_PAIRS
    counts = count_points_in_boxes(T, points, boxes)
    expected = (np.abs(points[None, :, 0]) <= width[:, None] / 2).sum(1)
    np.testing.assert_array_equal(counts, expected)


@pytest.mark.parametrize("seed", range(5))
def test_the_lowest_point_of_a_tilted_pose_is_the_lowest_corner(seed):
    rng = np.random.default_rng(seed)
    T = np.stack([_pose(100 * seed + k) for k in range(20)])
    normal = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])    # a tilted plane
    offset = 0.03
    openings = rng.uniform(0.0, GRIPPER.stroke_m, len(T))
    lowest = lowest_point_m(T, gripper_boxes(openings), normal=normal, offset_m=offset)
    for k in range(len(T)):
        corners = np.concatenate([box.corners() for box in GRIPPER.collision_boxes(openings[k]).values()])
        assert lowest[k] == pytest.approx(float((_to_frame(T[k], corners) @ normal + offset).min()), abs=1e-12)


def test_bad_boxes_and_poses_are_refused():
    with pytest.raises(ValueError, match="opening_m"):
        gripper_boxes(0.2)
    with pytest.raises(ValueError, match="sweep_m"):
        gripper_boxes(sweep_m=-0.1)
    with pytest.raises(ValueError, match="hi must not be below lo"):
        GripperBoxes.shared([[0, 0, 0]], [[-1, 0, 0]], ("x",))
    with pytest.raises(ValueError, match="T_frame_gripper"):
        any_point_in_boxes(np.eye(3), np.zeros((1, 3)), gripper_boxes())
    with pytest.raises(ValueError, match="box sets"):
        any_point_in_boxes(np.stack([np.eye(4)] * 3), np.zeros((1, 3)), gripper_boxes([0.01, 0.02]))


def test_shifted_boxes_count_as_the_poses_moved_by_the_shift():
    # The coarse adjustment's y change: one pose, its G shifted along y, equals a batch of moved poses.
    rng = np.random.default_rng(7)
    points_G = rng.uniform((-0.07, -0.06, -0.4), (0.07, 0.06, 0.06), (3000, 3))
    boxes = gripper_boxes(0.04)
    dy = np.arange(-22, 23) * 0.001
    moved = np.tile(np.eye(4), (len(dy), 1, 1))
    moved[:, 1, 3] = dy
    shifted = collision.count_points_in_shifted_boxes(points_G, boxes, dy)
    np.testing.assert_array_equal(shifted, count_points_in_boxes(moved, points_G, boxes))
    assert shifted.min() < shifted.max()
    along_x = collision.count_points_in_shifted_boxes(points_G, boxes, dy, axis=0)
    moved[:, 1, 3], moved[:, 0, 3] = 0.0, dy
    np.testing.assert_array_equal(along_x, count_points_in_boxes(moved, points_G, boxes))

"""Issue 13, defects 1-3 of the quality measure: exact outermost points on thin walls, the
finger's thickness in the collision check, a cost that follows the region the poses touch.

Each of the first two groups failed on the code before the fix (commit d36a15a); the third tests
the mechanism that bounds the cost (never a timing: speed is measured in bench/quality.py)."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from services.refine.quality import LEFT, RIGHT, evaluate_batch, evaluate_reference, validate_inputs
from services.refine.quality import normals
from services.refine.quality.projection import default_finger_thickness_px, reach_px, swept_offsets_px
from tests.refine import quality_shapes as shapes
from tests.refine.test_quality_batch import assert_same

R_PX, W_PX, N_LINES = 120, 20, 10
X0, Y0 = shapes.CENTRE


def cup_from_top(outer_px: float, wall_px: float, centre=(X0, Y0), height=shapes.HEIGHT, width=shapes.WIDTH):
    """A thin ring: the pixels whose centres lie within [outer - wall, outer] of the centre."""
    rows, cols = np.mgrid[0:height, 0:width]
    distance = np.hypot(cols - centre[0], rows - centre[1])
    return ((distance <= outer_px) & (distance > outer_px - wall_px)).astype(np.uint8)


def first_and_last_on_object(mask, q, k, line, dr_inner):
    """By brute force: the first and last point of the line (1 px apart, as the measure reads it)
    whose nearest pixel is object, as indices into dr_inner."""
    x, y, theta = q.poses[k]
    c, s = math.cos(theta), math.sin(theta)
    dw = q.line_offset_px[line]
    px = x - dw * s + dr_inner * c
    py = y + dw * c + dr_inner * s
    cols, rows = np.rint(px).astype(int), np.rint(py).astype(int)
    inside = (rows >= 0) & (rows < mask.shape[0]) & (cols >= 0) & (cols < mask.shape[1])
    on = np.zeros(len(px), bool)
    on[inside] = mask[rows[inside], cols[inside]] != 0
    hits = np.flatnonzero(on)
    return (hits[0], hits[-1]) if hits.size else (None, None)


# --- defect 1: thin walls -------------------------------------------------------------------------

def test_a_cups_thin_wall_gives_the_exact_outermost_point():
    # A 4 px wall at radius 45..48 px: seen from the centre at theta 0 the first object pixel of
    # the middle line is column X0 - 48 (grasp distance -48), the last X0 + 48. The text's coarse
    # search (d_step 11: columns X0 - 49, X0 - 38, ...) stepped over the wall and found nothing.
    cup = cup_from_top(48, 4)
    q = evaluate_batch(cup, np.array([[X0, Y0, 0.0], [X0, Y0, math.pi / 2]]), R_PX, W_PX, 1)
    assert not q.missing.any() and not q.collision.any()
    assert np.all(q.grasp_distance_px[:, LEFT, 0] == -48)
    assert np.all(q.grasp_distance_px[:, RIGHT, 0] == 48)
    assert np.all(q.features[:, 0] == 0)  # centred: no translation


@pytest.mark.parametrize("wall_px", [2, 4, 6])
def test_every_line_finds_the_first_and_last_wall_pixel(wall_px):
    # Poses all over a thin-walled cup, any theta: each line's grasp points are its first and last
    # object pixels, found by brute force over the line's points.
    cup = cup_from_top(50, wall_px)
    rng = np.random.default_rng(wall_px)
    poses = np.column_stack([rng.uniform(X0 - 60, X0 + 60, 150), rng.uniform(Y0 - 60, Y0 + 60, 150),
                             rng.uniform(0, math.pi, 150)])
    q = evaluate_batch(cup, poses, R_PX, W_PX, N_LINES)
    dr = swept_offsets_px(R_PX, 0.0)[0]  # the points between the line ends
    checked = 0
    for k in np.flatnonzero(~q.collision):
        for line in range(N_LINES):
            first, last = first_and_last_on_object(cup, q, k, line, dr)
            if first is None:
                assert np.isnan(q.grasp_distance_px[k, :, line]).all()
                continue
            assert q.grasp_distance_px[k, LEFT, line] == dr[first]
            assert q.grasp_distance_px[k, RIGHT, line] == dr[last]
            checked += 1
    assert checked > 300


# --- defect 2: the finger's thickness -------------------------------------------------------------

def block_and_post(gap_px: int, post_px: int = 3):
    """A 60 px block centred on X0 and a thin post beside it, ``gap_px`` beyond the left end of
    the grasp lines of a pose at (X0, Y0, theta 0) with r = 120 (the end is at column X0 - 60)."""
    mask = shapes.rectangle(30, 50)
    left_end = X0 - R_PX // 2
    mask[Y0 - 40 : Y0 + 40, left_end - gap_px - post_px + 1 : left_end - gap_px + 1] = 1
    return mask


def test_a_finger_whose_thickness_lands_on_the_object_collides():
    # The post lies 5-7 px outside the line ends: free at the end points (the text's check), but
    # under the 10 mm (14 px at r = 120 px for 85 mm) finger. Before the fix this scored 0.99.
    sil = block_and_post(gap_px=5)
    pose = np.array([[X0, Y0, 0.0], [X0, Y0, math.pi]])  # the post under the left, then the right finger
    assert default_finger_thickness_px(R_PX) == pytest.approx(120 * 10 / 85)
    q = evaluate_batch(sil, pose, R_PX, W_PX, N_LINES)
    assert q.collision.all() and np.all(q.score == 0)
    assert_same(q, evaluate_reference(sil, pose, R_PX, W_PX, N_LINES))
    # Only the end points, as in sec. 3.2.1: the pose scores high.
    ends_only = evaluate_batch(sil, pose, R_PX, W_PX, N_LINES, finger_thickness_px=0.0)
    assert not ends_only.collision.any() and np.all(ends_only.score > 0.95)


def test_a_post_beyond_the_finger_is_no_collision():
    thickness = default_finger_thickness_px(R_PX)
    beyond = block_and_post(gap_px=math.ceil(thickness) + 2)
    under = block_and_post(gap_px=math.floor(thickness) - 1)
    pose = np.array([[X0, Y0, 0.0]])
    assert not evaluate_batch(beyond, pose, R_PX, W_PX, N_LINES).collision[0]
    assert evaluate_batch(under, pose, R_PX, W_PX, N_LINES).collision[0]
    thick = evaluate_batch(beyond, pose, R_PX, W_PX, N_LINES, finger_thickness_px=thickness + 4)
    assert thick.collision[0]


def test_the_rim_of_a_cup_under_a_finger_collides():
    # A cup (outer radius 70, wall 5) grasped across its middle by a 120 px opening: the line ends
    # (radius 60) are in the hollow, the fingers' 14 px cover the wall (65..70): they land on it.
    cup = cup_from_top(70, 5)
    poses = np.array([[X0, Y0, t] for t in np.linspace(0, math.pi, 7)])
    assert evaluate_batch(cup, poses, R_PX, W_PX, N_LINES).collision.all()
    assert not evaluate_batch(cup, poses, R_PX, W_PX, N_LINES, finger_thickness_px=0.0).collision.any()


def test_finger_thickness_is_checked():
    sil = shapes.rectangle(30, 50)
    for bad, words in ((-1.0, "finite number of pixels in [0"), (float("nan"), "finite"), ("3", "real number")):
        with pytest.raises(ValueError, match=r"finger_thickness_px") as caught:
            evaluate_batch(sil, np.array([[X0, Y0, 0.0]]), R_PX, W_PX, N_LINES, finger_thickness_px=bad)
        assert words in str(caught.value)


# --- defect 3: the cost follows the region the poses touch ----------------------------------------

def big_canvas_with(mask, left: int, top: int, height=800, width=1280):
    canvas = np.zeros((height, width), mask.dtype)
    canvas[top : top + mask.shape[0], left : left + mask.shape[1]] = mask
    return canvas


def test_scores_on_a_big_canvas_equal_those_on_a_crop():
    spoon = shapes.spoon()
    rng = np.random.default_rng(1)
    poses = np.column_stack([rng.uniform(60, 340, 400), rng.uniform(40, 260, 400), rng.uniform(0, math.pi, 400)])
    small = evaluate_batch(spoon, poses, R_PX, W_PX, N_LINES)
    left, top = 517, 233
    moved = poses + [left, top, 0.0]
    big = evaluate_batch(big_canvas_with(spoon, left, top), moved, R_PX, W_PX, N_LINES)
    for field in ("score", "collision", "missing", "features", "grasp_distance_px", "contact", "normal"):
        np.testing.assert_array_equal(getattr(big, field), getattr(small, field), err_msg=field)
    # The points are float32 (what the search reads): equal to its precision at 1000 px.
    np.testing.assert_allclose(big.grasp_point_px, small.grasp_point_px + [left, top], rtol=0, atol=1e-3)
    assert (~small.collision & ~small.missing).sum() > 20


def test_pixels_beyond_the_poses_reach_are_never_read():
    # Whatever lies beyond the reach of every pose (object, noise, stray values of a wrong mask)
    # changes nothing: the measure reads only the points the poses' lines and windows cover.
    spoon = big_canvas_with(shapes.spoon(), 400, 200)
    rng = np.random.default_rng(2)
    poses = np.column_stack([rng.uniform(520, 640, 200), rng.uniform(330, 400, 200), rng.uniform(0, math.pi, 200)])
    clean = evaluate_batch(spoon, poses, R_PX, W_PX, N_LINES)
    reach = reach_px(R_PX, W_PX, default_finger_thickness_px(R_PX)) + normals.WINDOW_RADIUS
    noisy = (rng.uniform(size=spoon.shape) < 0.5).astype(np.uint8)
    x0, y0 = int(poses[:, 0].min()) - reach, int(poses[:, 1].min()) - reach
    x1, y1 = int(poses[:, 0].max()) + reach + 1, int(poses[:, 1].max()) + reach + 1
    noisy[y0 : y1 + 1, x0 : x1 + 1] = spoon[y0 : y1 + 1, x0 : x1 + 1]
    assert_same(evaluate_batch(noisy, poses, R_PX, W_PX, N_LINES), clean, atol=0)


def test_validation_neither_copies_nor_converts_the_mask():
    big = big_canvas_with(shapes.spoon(), 100, 100)
    for mask in (big, big.astype(bool)):
        inputs = validate_inputs(mask, np.array([[300.0, 300.0, 0.0]]), R_PX, W_PX, N_LINES)
        assert np.shares_memory(inputs.image, mask) and inputs.image.dtype == np.uint8


@pytest.mark.parametrize("count", [1, 12, 3000])
def test_contact_windows_are_summed_only_around_the_contacts(count):
    # Few contacts: each window summed by itself; many close together: maps over their box.
    # Both give the spelled-out window sums of eqs. (3.9)-(3.10), image borders included.
    mask = (cv2.GaussianBlur(np.random.default_rng(count).standard_normal((90, 120)), (0, 0), 3) > 0).astype(np.uint8)
    rng = np.random.default_rng(count + 1)
    cols, rows = rng.integers(0, 120, count), rng.integers(0, 90, count)
    sum_x, sum_y = normals.window_sums_at(mask * 255, cols, rows)
    expected = np.array([normals.window_sum(mask, c, r) for c, r in zip(cols, rows)])
    np.testing.assert_array_equal(np.stack([sum_x, sum_y], axis=1), expected)
    x0, y0, x1, y1 = normals.window_box(cols, rows)
    assert (x0, y0) == (cols.min() - 3, rows.min() - 3) and (x1, y1) == (cols.max() + 3, rows.max() + 3)

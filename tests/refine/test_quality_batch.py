"""The batch path equals the reference, and the measure is invariant to moving the picture."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from services.refine.quality import QualityBatch, evaluate_batch, evaluate_reference
from services.refine.quality.batch import CHUNK_POINTS
from services.refine.quality.projection import default_finger_thickness_px, swept_offsets_px
from tests.refine import quality_shapes as shapes

EXACT_FIELDS = ("collision", "missing", "contact", "rotation_direction")
FLOAT_FIELDS = (
    "score",
    "features",
    "feature_scores",
    "grasp_distance_px",
    "grasp_point_px",
    "normal",
    "contact_angle_deg",
    "translation_px",
)


def random_poses(silhouette: np.ndarray, count: int, seed: int, spread_px: float = 8.0) -> np.ndarray:
    """Half the centres near the outline (jittered by spread_px), half anywhere; any theta."""
    rng = np.random.default_rng(seed)
    height, width = silhouette.shape
    outline = silhouette.astype(bool) & ~cv2.erode(silhouette, np.ones((3, 3), np.uint8)).astype(bool)
    rows, cols = np.nonzero(outline)
    pick = rng.integers(0, len(rows), count // 2)
    near = np.column_stack([cols[pick], rows[pick]]) + rng.normal(0, spread_px, (count // 2, 2))
    anywhere = rng.uniform(0, 1, (count - count // 2, 2)) * [width - 1, height - 1]
    xy = np.clip(np.vstack([near, anywhere]), 0, [width - 1, height - 1])
    return np.column_stack([xy, rng.uniform(-2 * math.pi, 2 * math.pi, count)])


def assert_same(a: QualityBatch, b: QualityBatch, atol: float = 1e-9) -> None:
    for field in EXACT_FIELDS:
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    for field in FLOAT_FIELDS:
        np.testing.assert_allclose(getattr(a, field), getattr(b, field), rtol=0, atol=atol, err_msg=field)


SILHOUETTES = {
    "spoon": shapes.spoon(),
    "mug": shapes.mug_from_top(),
    "blobs0": shapes.blobs(0),
    "blobs1": shapes.blobs(1),
    "parallelogram": shapes.parallelogram(11, 0.5, 120),
}


@pytest.mark.parametrize("name", SILHOUETTES)
@pytest.mark.parametrize("r, w, n", [(120, 20, 10), (47.5, 9, 3), (30, 6.5, 1)])
def test_batch_equals_reference(name, r, w, n):
    silhouette = SILHOUETTES[name]
    poses = random_poses(silhouette, 300, seed=list(SILHOUETTES).index(name) * 100 + n, spread_px=r / 4)
    batch = evaluate_batch(silhouette, poses, r, w, n)
    assert_same(batch, evaluate_reference(silhouette, poses, r, w, n))
    valid = ~batch.collision & ~batch.missing
    assert valid.mean() > 0.05 and (batch.collision | batch.missing).any()  # scored and zeroed poses met


def test_batch_equals_reference_across_chunks_and_many_lines():
    silhouette = SILHOUETTES["blobs1"]
    poses = random_poses(silhouette, 1300, seed=7, spread_px=20)
    points = len(swept_offsets_px(80, default_finger_thickness_px(80))[0])  # read on each line
    assert len(poses) > 2 * CHUNK_POINTS // (24 * points)  # 3 chunks or more
    assert_same(evaluate_batch(silhouette, poses, 80, 24, 24), evaluate_reference(silhouette, poses, 80, 24, 24))


def test_gripper_larger_than_the_image():
    silhouette = shapes.blobs(3, height=40, width=30)
    poses = random_poses(silhouette, 60, seed=8)
    q = evaluate_batch(silhouette, poses, 900, 120, 12)
    assert not q.collision.any() and (~q.missing).any()
    assert_same(q, evaluate_reference(silhouette, poses, 900, 120, 12))


def test_batch_does_not_depend_on_its_neighbours():
    silhouette = SILHOUETTES["spoon"]
    poses = random_poses(silhouette, 40, seed=3)
    together = evaluate_batch(silhouette, poses, 120, 20, 10)
    for k in range(len(poses)):
        alone = evaluate_batch(silhouette, poses[k : k + 1], 120, 20, 10)
        assert alone.score[0] == together.score[k]
        np.testing.assert_array_equal(alone.features[0], together.features[k])


def test_uint8_and_bool_silhouettes_agree():
    silhouette = SILHOUETTES["mug"]
    poses = random_poses(silhouette, 200, seed=5)
    as_bool = evaluate_batch(silhouette.astype(bool), poses, 100, 20, 8)
    assert_same(as_bool, evaluate_batch(silhouette * 255, poses, 100, 20, 8), atol=0)


def test_no_poses():
    q = evaluate_batch(SILHOUETTES["spoon"], np.zeros((0, 3)), 120, 20, 10)
    assert len(q) == 0 and q.features.shape == (0, 4) and q.normal.shape == (0, 2, 10, 2)


# --- invariances: move the silhouette and the poses together -------------------------------------
R_PX, W_PX, N_LINES = 100, 20, 10
INVARIANCE_POSES = 600


def _invariant(before: QualityBatch, after: QualityBatch) -> None:
    """The same features up to a pixel tie in rounding (allowed for at most 0.5 % of poses)."""
    assert np.array_equal(before.collision, after.collision)
    assert np.array_equal(before.missing, after.missing)
    differs = ~np.isclose(before.score, after.score, rtol=0, atol=1e-9)
    differs |= ~np.all(np.isclose(before.features, after.features, rtol=0, atol=1e-9, equal_nan=True), axis=1)
    assert differs.mean() <= 0.005
    assert ((~before.collision & ~before.missing).mean()) > 0.1


@pytest.fixture(scope="module")
def spoon_case():
    silhouette = shapes.spoon()
    poses = random_poses(silhouette, INVARIANCE_POSES, seed=11)
    return silhouette, poses, evaluate_batch(silhouette, poses, R_PX, W_PX, N_LINES)


def test_translation_invariance(spoon_case):
    silhouette, poses, before = spoon_case
    dx, dy = 37, 21
    moved = np.zeros((silhouette.shape[0] + dy, silhouette.shape[1] + dx), np.uint8)
    moved[dy:, dx:] = silhouette
    _invariant(before, evaluate_batch(moved, poses + [dx, dy, 0], R_PX, W_PX, N_LINES))


@pytest.mark.parametrize("quarter_turns", [1, 2, 3])
def test_rotation_by_90_degrees(spoon_case, quarter_turns):
    silhouette, poses, before = spoon_case
    x, y, theta = poses.T.copy()
    for _ in range(quarter_turns):  # np.rot90: (x, y) -> (y, W - 1 - x), theta -> theta - pi/2
        width = silhouette.shape[1]
        silhouette = np.rot90(silhouette)
        x, y, theta = y, width - 1 - x, theta - math.pi / 2
    after = evaluate_batch(np.ascontiguousarray(silhouette), np.column_stack([x, y, theta]), R_PX, W_PX, N_LINES)
    _invariant(before, after)
    assert np.array_equal(before.rotation_direction, after.rotation_direction)


def test_mirror(spoon_case):
    silhouette, poses, before = spoon_case
    width = silhouette.shape[1]
    mirrored = np.fliplr(silhouette).copy()
    mirrored_poses = np.column_stack([width - 1 - poses[:, 0], poses[:, 1], math.pi - poses[:, 2]])
    after = evaluate_batch(mirrored, mirrored_poses, R_PX, W_PX, N_LINES)
    _invariant(before, after)
    # A mirror turns the sense of rotation around.
    assert np.array_equal(before.rotation_direction, -after.rotation_direction)
    assert (before.rotation_direction != 0).any()


def test_theta_plus_pi_is_the_same_gripper(spoon_case):
    silhouette, poses, before = spoon_case
    _invariant(before, evaluate_batch(silhouette, poses + [0, 0, math.pi], R_PX, W_PX, N_LINES))


@pytest.mark.parametrize("r", [1.01, 2.0, 3.0, 5.5])
def test_tiny_openings(r):
    # d_step is 1 or 2 points here: the fine search has nothing or one point to read.
    silhouette = shapes.blobs(4, height=30, width=30)
    silhouette[:, 9:22] = 0
    silhouette[:, 15] = 1
    poses = np.vstack([random_poses(silhouette, 200, seed=9, spread_px=1), [[15.0, 10.0, 0.0]]])
    q = evaluate_batch(silhouette, poses, r, 3, 2)
    assert_same(q, evaluate_reference(silhouette, poses, r, 3, 2))
    if r < 3:  # the middle point of each line falls on the one-pixel line, the ends beside it
        assert q.score[-1] == 1

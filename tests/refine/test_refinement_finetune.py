"""Quality measure-based finetuning, sec. 6.4.2 and Algorithm 6.2, on drawn silhouettes."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.refine.refinement.finetune import evaluate, finetune, pose_in_plane
from services.refine.refinement.geometry import planar
from services.refine.refinement.params import DEFAULT_PARAMS, SILHOUETTE_PIXEL_M
from services.refine.refinement.silhouette import Silhouette, image_shape, skeleton_points

MAX_SKELETON_ITERATIONS, SCORE_THRESHOLD = DEFAULT_PARAMS.max_skeleton_iterations, DEFAULT_PARAMS.score_threshold


def _silhouette(draw) -> Silhouette:
    mask = np.zeros(image_shape(), np.uint8)
    draw(mask)
    return Silhouette(mask.astype(bool), np.eye(4), SILHOUETTE_PIXEL_M, "mask")


def _shift(sil: Silhouette, dx_px: float, dy_px: float) -> Silhouette:
    """The same silhouette seen from a plane pose moved by (dx, dy) pixels: the object moves by -(dx, dy)."""
    M = np.float32([[1, 0, -dx_px], [0, 1, -dy_px]])
    mask = cv2.warpAffine(sil.mask.astype(np.uint8), M, sil.mask.shape[::-1], flags=cv2.INTER_NEAREST)
    T = planar(dx_px * sil.pixel_m, dy_px * sil.pixel_m, 0.0)
    return Silhouette(mask.astype(bool), T, sil.pixel_m, sil.source)


def _bar(mask):  # 37 px (30 mm) wide along x, 150 px long along y, through the centre
    cv2.rectangle(mask, (123 - 18, 123 - 75), (123 + 18, 123 + 75), 1, -1)


def _l_shape(mask):
    cv2.rectangle(mask, (60, 100), (190, 130), 1, -1)
    cv2.rectangle(mask, (160, 30), (190, 130), 1, -1)


def test_a_pose_off_the_centre_moves_onto_the_skeleton_and_its_score_rises():
    # The plane pose sits 70 px along the bar from its centre, 5 px inside its end: the fingers
    # (27 px wide) hang over the end.
    sil = _shift(_silhouette(_bar), 0.0, 70.0)
    result = finetune(sil)
    assert result.input_score < SCORE_THRESHOLD
    assert result.score > result.input_score + 0.1
    skeleton = skeleton_points(sil)
    distance_px = np.hypot(*(skeleton - result.pose_px[:2]).T).min()
    assert distance_px <= 1.5
    # and the pose is on the bar, inside its end
    x, y, _ = result.pose_px
    assert abs(x - 123) <= 2 and y < 123 + 15
    # the refined pose really scores what it claims on this silhouette
    assert evaluate(sil, [result.pose_px]).score[0] == pytest.approx(result.score, abs=1e-9)


def test_a_good_pose_is_kept_without_visiting_the_skeleton():
    sil = _silhouette(_bar)
    result = finetune(sil)
    assert result.input_score > SCORE_THRESHOLD
    assert result.iterations == 0 and result.reached_threshold
    np.testing.assert_allclose(result.T_base_grasp, np.eye(4), atol=1e-12)


def test_algorithm_6_2_warns_after_100_skeleton_points():
    # A band wider than the open gripper: every pose collides, nothing reaches the threshold.
    sil = _silhouette(lambda m: cv2.rectangle(m, (10, 60), (236, 186), 1, -1))
    assert len(skeleton_points(sil)) > MAX_SKELETON_ITERATIONS + 1
    result = finetune(sil)
    assert result.exceeded_iterations and not result.reached_threshold
    assert result.iterations == MAX_SKELETON_ITERATIONS + 1
    assert result.score == 0.0
    np.testing.assert_allclose(result.T_base_grasp, np.eye(4), atol=1e-12)  # nothing better: the input


@pytest.mark.parametrize("seed", range(6))
def test_finetuning_never_lowers_the_score(seed):
    rng = np.random.default_rng(seed)
    base = _silhouette(_l_shape if seed % 2 else _bar)
    sil = _shift(base, *rng.uniform(-40, 40, 2))
    result = finetune(sil)
    assert result.score >= result.input_score
    assert evaluate(sil, [result.pose_px]).score[0] == pytest.approx(result.score, abs=1e-9)


def test_pose_in_plane_round_trips_a_planar_change():
    sil = _silhouette(_bar)
    T = planar(0.01, -0.02, 0.3)
    x, y, theta = pose_in_plane(sil, T)
    np.testing.assert_allclose(sil.to_G(np.array([x, y])), (0.01, -0.02), atol=1e-12)
    assert theta == pytest.approx(0.3)


def test_the_iteration_limit_and_the_threshold_are_parameters():
    from services.refine.refinement.params import RefinementParams

    sil = _silhouette(lambda m: cv2.rectangle(m, (10, 60), (236, 186), 1, -1))
    result = finetune(sil, params=RefinementParams(max_skeleton_iterations=5))
    assert result.exceeded_iterations and result.iterations == 6
    # The bar's centre pose scores above 0.95; with a threshold above its score it is searched further.
    bar = _silhouette(_bar)
    strict = finetune(bar, params=RefinementParams(score_threshold=1.0))
    assert strict.input_score < 1.0 and strict.iterations > 0


@pytest.mark.parametrize("field, value", [("score_threshold", 0.0), ("score_threshold", 1.5),
                                          ("max_skeleton_iterations", 0), ("depth_clearance_m", -0.001)])
def test_bad_refinement_parameters_name_the_field(field, value):
    from services.refine.refinement.params import RefinementParams

    with pytest.raises(ValueError, match=field):
        RefinementParams(**{field: value})

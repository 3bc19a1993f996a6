"""Shapes whose quality features are known by hand (dissertation chapter 3)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from tests.refine import quality_shapes as shapes

from services.refine.quality import FEATURE_NAMES, LEFT, RIGHT, evaluate_batch
from services.refine.quality.params import DEFAULT_QUALITY
from services.refine.quality.projection import line_offsets_px
from services.refine.quality.scoring import combined_score, feature_scores

SECONDARY_CONTACT_TOL_PX = DEFAULT_QUALITY.secondary_contact_tol_px

R_PX, W_PX, N_LINES = 120, 20, 10
D_T, R_R, S_A, S_F = range(4)
X0, Y0 = shapes.CENTRE


def evaluate(silhouette, *poses, r=R_PX, w=W_PX, n=N_LINES):
    return evaluate_batch(silhouette, np.array(poses, float), r, w, n)


def test_feature_names_match_columns():
    assert FEATURE_NAMES == ("D_t", "R_r_deg", "S_a_deg", "S_f_px")


@pytest.mark.parametrize("angle", [0.0, 0.4, 1.0, math.pi / 2, 2.5])
def test_centred_rectangle_scores_high(angle):
    # 60 px across the closing direction: inside the 120 px opening, wider than the 20 px finger.
    q = evaluate(shapes.rectangle(30, 50, angle_rad=angle), (X0, Y0, angle), (X0, Y0, angle + math.pi))
    assert not q.collision.any() and not q.missing.any()
    assert np.all(q.features[:, D_T] <= 1 / R_PX)
    assert np.all(q.features[:, R_R] == 0)
    assert np.all(q.features[:, S_A] < 1.0)
    assert np.all(q.features[:, S_F] == 0)  # every line touches both faces
    assert np.all(q.score > 0.99)
    assert q.contact.all()


@pytest.mark.parametrize("offset_px", [5, 10, 20, 28])
@pytest.mark.parametrize("angle", [0.0, math.pi / 2, 0.7])
def test_offset_rectangle_translation_is_2d_over_r(offset_px, angle):
    c, s = math.cos(angle), math.sin(angle)
    # Move the gripper back along its closing direction: the object sits offset_px ahead of it.
    q = evaluate(shapes.rectangle(30, 50, angle_rad=angle), (X0 - offset_px * c, Y0 - offset_px * s, angle))
    assert q.features[0, D_T] == pytest.approx(2 * offset_px / R_PX, abs=1 / R_PX)
    assert q.translation_px[0] == pytest.approx(offset_px, abs=1.0)
    assert q.feature_scores[0, D_T] == pytest.approx(1 - 2 * offset_px / R_PX, abs=1 / R_PX)
    assert q.score[0] < 1 - 0.9 * (2 * offset_px - 2) / R_PX


@pytest.mark.parametrize("edge_deg", [15, 20, 30])
def test_oblique_edges_give_contact_angle(edge_deg):
    # Symmetric trapezoid: both faces lean by edge_deg; both primaries lie on the widest line.
    q = evaluate(shapes.trapezoid(15, math.radians(edge_deg), 120), (X0, Y0, 0.0))
    assert q.features[0, S_A] == pytest.approx(edge_deg, abs=1.5)
    assert q.features[0, R_R] == 0 and q.rotation_direction[0] == 0
    assert q.features[0, D_T] <= 1 / R_PX
    contact_beta = q.contact_angle_deg[0][q.contact[0]]
    assert np.all(np.abs(np.abs(contact_beta) - edge_deg) < 5)
    # Both faces lean out towards the bottom: normals point up (-y = {G} -y at theta 0), beta < 0.
    assert np.all(contact_beta < 0)
    assert q.feature_scores[0, S_A] == pytest.approx(1 - q.features[0, S_A] / 60)


@pytest.mark.parametrize("edge_deg", [15, 25, 35])
def test_parallelogram_must_rotate(edge_deg):
    # Both faces lean the same way ('/'): the primaries are on opposite outer lines, a couple.
    q = evaluate(shapes.parallelogram(30, math.radians(edge_deg), 120), (X0, Y0, 0.0))
    assert q.features[0, R_R] > 0
    assert q.features[0, R_R] == pytest.approx(edge_deg, abs=4)
    assert q.features[0, S_A] == pytest.approx(edge_deg, abs=3)
    # Left push low (+y), right push high: the object turns towards decreasing theta.
    assert q.rotation_direction[0] == -1
    mirror_image = np.fliplr(shapes.parallelogram(30, math.radians(edge_deg), 120)).copy()
    mirrored = evaluate(mirror_image, (shapes.WIDTH - 1 - X0, Y0, math.pi))
    assert mirrored.rotation_direction[0] == 1
    assert mirrored.features[0, R_R] == pytest.approx(q.features[0, R_R])
    straight = evaluate(shapes.rectangle(30, 60), (X0, Y0, 0.0))
    assert q.score[0] < straight.score[0] - 0.2


def test_contact_region_off_centre_gives_force_offset():
    # The object's top edge is at the pose row: only the lines at dw > 0 reach it.
    q = evaluate(shapes.rectangle(30, 50, centre=(X0, Y0 + 50)), (X0, Y0, 0.0))
    dw = line_offsets_px(W_PX, N_LINES)
    on_object = dw > 0
    assert np.array_equal(q.contact[0, LEFT], on_object) and np.array_equal(q.contact[0, RIGHT], on_object)
    # Force zone centre (dw_6 + dw_10) / 2 averaged with the grasp region centre (the same): eq. (3.20).
    expected = (dw[on_object].min() + dw[on_object].max()) / 2
    assert q.features[0, S_F] == pytest.approx(expected)
    assert q.feature_scores[0, S_F] == pytest.approx(np.interp(expected, [0, W_PX / 4, W_PX / 2], [1, 0.75, 0]))
    centred = evaluate(shapes.rectangle(30, 50, centre=(X0, Y0 + 50)), (X0, Y0 + 10, 0.0))
    assert centred.features[0, S_F] == 0


def test_collision_when_a_finger_lands_on_the_object():
    wide = shapes.rectangle(70, 50)  # 140 px across, wider than the 120 px opening
    speck = shapes.blank()
    speck[Y0, X0 - R_PX // 2] = 1  # right under the left finger's end point of the middle line
    q = evaluate(wide, (X0, Y0, 0.0))
    assert q.collision[0] and not q.missing[0] and q.score[0] == 0
    assert np.isnan(q.features[0]).all() and np.isnan(q.grasp_distance_px[0]).all()
    assert evaluate(speck, (X0, Y0 + 0.2, 0.0), n=1).collision[0]
    assert not evaluate(wide, (X0, Y0, math.pi / 2)).collision[0]  # 100 px tall that way


def test_missing_when_nothing_is_between_the_fingers():
    rect = shapes.rectangle(30, 20)
    q = evaluate(rect, (10, 10, 0.0), (X0, Y0 - 20 - W_PX / 2 - 2, 0.0))  # far away; just beside the fingers
    assert q.missing.all() and not q.collision.any()
    assert np.all(q.score == 0) and np.isnan(q.features).all()


def test_runs_thinner_than_the_coarse_step_are_found_exactly():
    # Issue 13, defect 1 (failed before: d_step = round(sqrt(120)) = 11 stepped over this run).
    # r = 120: at theta 0 point j of a line is at column X0 - 60 + j; a run at j 12..20 lies
    # between the coarse points j = 11 and 22 of the text's search (eqs. 3.5-3.6).
    thin = shapes.blank()
    thin[:, X0 - 60 + 12 : X0 - 60 + 21] = 1
    q = evaluate(thin, (X0, Y0, 0.0))
    assert not q.missing[0] and not q.collision[0]
    assert np.all(q.grasp_distance_px[0, LEFT] == -60 + 12)
    assert np.all(q.grasp_distance_px[0, RIGHT] == -60 + 20)
    assert q.features[0, D_T] == pytest.approx(abs(-48 - 40) / R_PX)


def test_secondary_contacts_follow_the_threshold():
    # A step face: left grasp distances differ by 1 px on half the lines, by 3 px on the others.
    sil = shapes.blank()
    sil[: Y0, X0 - 30 :] = 1
    sil[Y0:, X0 - 30 + 3 :] = 1
    sil[:, X0 + 31 :] = 0
    q = evaluate(sil, (X0, Y0, 0.0))
    dw = line_offsets_px(W_PX, N_LINES)
    assert 1 < SECONDARY_CONTACT_TOL_PX < 3
    assert np.array_equal(q.contact[0, LEFT], Y0 + dw < Y0)  # only the lines on the outer step
    assert q.contact[0, RIGHT].all()


def test_one_grasp_line():
    q = evaluate(shapes.rectangle(30, 50), (X0, Y0, 0.0), (X0 + 0.3, Y0 - 7, 0.2), n=1)
    assert q.grasp_distance_px.shape == (2, 2, 1)
    assert np.all(q.features[:, S_F] == 0) and np.all(q.features[:, R_R] == 0)
    assert q.score[0] == pytest.approx(1.0)


def test_normalization_and_weighting_of_sec_3_3():
    features = np.array(
        [
            [0.5, 30.0, 60.0, W_PX / 4],
            [1.5, 90.0, 0.0, W_PX / 2],
            [0.0, 0.0, 15.0, 3 * W_PX / 8],
        ]
    )
    scores = feature_scores(features, W_PX)
    assert np.allclose(scores, [[0.5, 0.5, 0.0, 0.75], [0.0, 0.0, 1.0, 0.0], [1.0, 1.0, 0.75, 0.375]])
    # S = k s_min + (1 - k) mean(others), k = 0.9 (eq. 3.21)
    expected = [0.9 * 0 + 0.1 * (0.5 + 0.5 + 0.75) / 3, 0.9 * 0 + 0.1 * 1 / 3, 0.9 * 0.375 + 0.1 * 2.75 / 3]
    assert np.allclose(combined_score(scores), expected)
    assert combined_score(np.array([1.0, 1.0, 1.0, 0.0])) == pytest.approx(0.1)


def test_the_weight_of_the_worst_feature_is_a_parameter():
    from services.refine.quality import QualityParams

    scores = np.array([1.0, 1.0, 1.0, 0.0])
    assert combined_score(scores, QualityParams(min_score_weight=0.5)) == pytest.approx(0.5 * 0 + 0.5 * 1.0)
    with pytest.raises(ValueError, match="min_score_weight"):
        QualityParams(min_score_weight=1.5)

"""Grasp depth refinement, sec. 6.3: eqs. (6.21)-(6.30)."""
from __future__ import annotations

import numpy as np
import pytest

from services.refine.refinement import synthetic as S
from services.refine.refinement.depth import refine_depth
from services.refine.refinement.params import DEFAULT_PARAMS

from tests.refine.refinement_scenes import G, box_top_down, fingertip_z, palm_z, upright_cylinder_side

DEPTH_CLEARANCE_M = DEFAULT_PARAMS.depth_clearance_m

NOISE = 4 * S.NOISE_M  # the nearest of a few thousand noisy points lies up to about 4 sigma out
MIDDLE_MARGIN_M = DEFAULT_PARAMS.middle_margin_m
NARROW = (0.04, 0.05, 0.05)  # a box 40 mm across the fingers: d_gd passes its middle by 10 mm


def test_the_equations_on_exact_points():
    # In G of an identity pose: an object point 0.05 ahead between the fingers, a point in ROI-2.
    T = np.eye(4)
    obj = np.array([[0.0, 0.0, 0.05], [0.01, 0.0, 0.07]])
    scene = np.array([[0.047, 0.0, 0.09]])  # beside the +x finger, before oz_min + g_fl
    r = refine_depth(T, obj, scene)
    g_fz, g_pz, d_gd = G.fingertip_z_m, G.palm_z_m, G.desired_grasp_depth_m
    assert r.oz_min_m == pytest.approx(0.05)
    assert r.oz_min23_m == pytest.approx(0.09)
    assert r.dz_min_m == pytest.approx(0.05 - g_fz)  # (6.22)
    assert r.dz_desired_m == pytest.approx(0.05 - g_fz + d_gd)  # (6.23)
    assert r.dz_max1_m == pytest.approx(0.05 + g_pz - DEPTH_CLEARANCE_M)  # (6.28)
    assert r.dz_max2_m == pytest.approx(0.09 - g_fz - DEPTH_CLEARANCE_M)  # (6.29)
    assert r.dz_m == pytest.approx(min(r.dz_desired_m, r.dz_max1_m, r.dz_max2_m))  # (6.21), (6.24)
    np.testing.assert_allclose(r.T_base_grasp[:3, 3], (0.0, 0.0, r.dz_m))  # (6.30)


def test_a_too_shallow_grasp_is_deepened_to_d_gd():
    # 40 mm across the fingers: d_gd (30 mm) reaches past the middle (20 mm) by more than the margin
    case = box_top_down(size=NARROW, tips_below_top_m=-0.02)  # fingertips 20 mm above the top
    r = refine_depth(case.T, case.obj, case.scene)
    top = case.obj[:, 2].max()
    assert r.dz_m == pytest.approx(0.02 + G.desired_grasp_depth_m, abs=NOISE)
    assert fingertip_z(r.T_base_grasp) == pytest.approx(top - G.desired_grasp_depth_m, abs=NOISE)
    assert not r.limited and not r.shallow


def test_a_grasp_whose_palm_would_hit_the_object_is_raised():
    case = box_top_down(size=(*NARROW[:2], 0.12), tips_below_top_m=G.finger_length_m + 0.01)  # palm 10 mm inside
    top = case.obj[:, 2].max()
    assert palm_z(case.T) < top
    r = refine_depth(case.T, case.obj, case.scene)
    assert r.dz_m < 0
    assert palm_z(r.T_base_grasp) > top
    assert fingertip_z(r.T_base_grasp) == pytest.approx(top - G.desired_grasp_depth_m, abs=NOISE)


def test_the_fingertips_stop_above_the_table_under_a_thin_object():
    inside = S.rectangle_footprint((0.5, 0.0), (0.07, 0.035), 0.0)
    obj, scene = S.flat_on_table(inside, 0.008)
    T = S.top_down((0.5, 0.0, 0.008 + G.fingertip_z_m), closing_xy=(0.0, 1.0))  # across the 70 mm side
    r = refine_depth(T, obj, scene)
    assert r.limited and not r.shallow
    tip = fingertip_z(r.T_base_grasp)
    assert DEPTH_CLEARANCE_M - NOISE <= tip <= DEPTH_CLEARANCE_M + NOISE
    assert tip < 0.008


def test_a_fingertip_stops_above_a_lower_object_in_its_path():
    # a 20 mm box under the +x finger's column, beside the 50 mm target
    rng = np.random.default_rng(0)
    target = S.box((0.05, 0.05, 0.05), S.pose((0.5, 0.0, 0.025)), rng)
    low = S.box((0.02, 0.05, 0.02), S.pose((0.5 + 0.047, 0.0, 0.01)), rng)
    scene = np.concatenate([S.table(rng, hidden_by=[target, low]), target, low])
    T = S.top_down((0.5, 0.0, 0.05 + G.fingertip_z_m))
    r = refine_depth(T, target, scene)
    assert r.dz_max2_m < r.dz_desired_m
    assert fingertip_z(r.T_base_grasp) == pytest.approx(0.02 + DEPTH_CLEARANCE_M, abs=NOISE)


def test_no_object_ahead_keeps_the_depth():
    case = box_top_down()
    T = case.T.copy()
    T[:3, 3] += (0.0, 0.1, 0.0)
    r = refine_depth(T, case.obj, case.scene)
    assert r.no_depth_data and r.dz_m == 0.0
    np.testing.assert_array_equal(r.T_base_grasp, T)


@pytest.mark.parametrize("radius", [0.025, 0.033, 0.036])
def test_a_side_grasp_of_a_cylinder_reaches_past_its_axis(radius):
    # d_gd alone stopped the fingertips 3-6 mm short of a can's axis (d36a15a): the closing squeezed
    # the can out of the hand. The fingertips now pass the middle of the section by the margin.
    case = upright_cylinder_side(radius_m=radius)
    r = refine_depth(case.T, case.obj, case.scene)
    axis_x = 0.5
    tip_x = (r.T_base_grasp @ (0.0, 0.0, G.fingertip_z_m, 1.0))[0]
    assert r.section_width_m == pytest.approx(2 * radius, abs=0.004)
    assert tip_x - axis_x == pytest.approx(MIDDLE_MARGIN_M, abs=0.003)
    assert tip_x - axis_x > 0.006
    assert not r.limited


def test_a_wide_box_from_above_is_grasped_past_its_middle_down_to_the_table():
    # 70 mm across the fingers, 30 mm tall: the middle is 35 mm down, so the table stops the tips
    obj, scene = S.box_on_table(seed=4, size_m=(0.07, 0.04, 0.03))
    T = S.top_down((0.5, 0.0, 0.03 + G.fingertip_z_m))
    r = refine_depth(T, obj, scene)
    assert r.grasp_depth_m == pytest.approx(0.035 + MIDDLE_MARGIN_M, abs=0.003)
    assert r.limited and fingertip_z(r.T_base_grasp) < 0.01

"""Grasp direction refinement, sec. 6.1: eqs. (6.12)-(6.16) and their effect on synthetic clouds."""
from __future__ import annotations

import numpy as np
import pytest

from services.refine.refinement.direction import (
    NO_SURFACE,
    SurfaceAngles,
    approach_angles,
    pitch_change,
    refine_direction,
    yaw_change,
)
from services.refine.refinement.geometry import to_frame
from services.refine.refinement.params import (
    PITCH_STEP_MAX_RAD,
    PITCH_TOTAL_MAX_RAD,
    YAW_MAX_CONFIDENT_RAD,
    YAW_MAX_UNSURE_RAD,
    YAW_TOTAL_MAX_RAD,
)

from tests.refine.refinement_scenes import (
    G,
    angle_deg,
    box_top_down,
    line_angle_deg,
    lying_can,
    tilted_box,
    upright_box_side,
    upright_cylinder_side,
)

NEG, POS = -2.0, 2.0


@pytest.mark.parametrize(
    "negative, positive, expected",
    [
        (NEG, POS, 0.0),  # no surface data: keep the pitch
        (-0.30, 0.30, 0.0),  # symmetric (a sphere's top): similar magnitudes
        (-0.05, 0.10, 0.0),  # within 0.175 of each other
        (NEG, 0.10, 0.10),  # one side missing: the other
        (NEG, 0.40, PITCH_STEP_MAX_RAD),  # limited by theta_pmax (eq. 6.12)
        (-0.40, POS, -PITCH_STEP_MAX_RAD),  # the limit holds for negative changes too
        (-0.05, 0.50, -0.05),  # not similar: the smaller magnitude (minmg, eq. 6.13)
        (0.08, 0.10, 0.08),  # one sign on both segments: a tilted face, not a symmetric pair
        (-0.10, -0.08, -0.08),
    ],
)
def test_pitch_change_follows_eqs_6_12_6_13(negative, positive, expected):
    assert pitch_change(SurfaceAngles(negative, positive)) == pytest.approx(expected)


@pytest.mark.parametrize(
    "left, right, expected",
    [
        ((NEG, 0.20), (NEG, 0.20), 0.20),  # eq 6.16 case 1: only the positive side
        ((NEG, 0.50), (NEG, 0.50), YAW_MAX_CONFIDENT_RAD),  # agreeing sides: loose limit (6.15)
        ((NEG, 0.50), (NEG, 0.20), YAW_MAX_UNSURE_RAD),  # disagreeing sides: strict limit
        ((-0.30, 0.30), (-0.30, 0.30), 0.0),  # case 2: symmetric, the average
        ((-0.05, 0.30), (-0.05, 0.30), -0.05),  # case 3: the smaller magnitude
        ((NEG, 0.30), (-0.10, 0.30), 0.30),  # a special value on one side zeroes that side (6.14)
        ((NEG, POS), (NEG, POS), 0.0),  # no data at all
    ],
)
def test_yaw_change_follows_eqs_6_14_6_16(left, right, expected):
    assert yaw_change(SurfaceAngles(*left), SurfaceAngles(*right)) == pytest.approx(expected)


def test_approach_angles_of_a_flat_top_are_small_and_of_a_tilted_top_one_sided():
    flat = box_top_down()
    P = to_frame(flat.T, flat.obj)
    angles = approach_angles(P[G.pitch_yaw_roi().contains(P)])
    assert abs(pitch_change(angles)) < np.radians(2)
    tilted = tilted_box(20)
    P = to_frame(tilted.T, tilted.obj)
    angles = approach_angles(P[G.pitch_yaw_roi().contains(P)])
    # the face rises towards one side only: that side has the tilt, the other no data
    smaller = min(abs(angles.negative_rad), abs(angles.positive_rad))
    assert smaller == pytest.approx(np.radians(20), abs=np.radians(3))
    assert NEG in (angles.negative_rad,) or POS in (angles.positive_rad,)


@pytest.mark.parametrize("tilt_deg", [15.0, -20.0])
def test_a_tilted_face_turns_the_pitch_towards_its_normal(tilt_deg):
    case = tilted_box(tilt_deg)
    result = refine_direction(case.T, case.obj)
    before = angle_deg(case.T[:3, 2], case.reference)
    after = angle_deg(result.T_base_grasp[:3, 2], case.reference)
    assert before == pytest.approx(abs(tilt_deg))
    assert after < 4.0
    assert abs(np.degrees(result.pitch_rad)) > abs(tilt_deg) - 4.0


def test_pitch_changes_at_most_35_degrees_in_all():
    case = tilted_box(50)
    result = refine_direction(case.T, case.obj)
    assert abs(result.pitch_rad) <= PITCH_TOTAL_MAX_RAD + 1e-9
    assert all(abs(s.pitch_rad) <= PITCH_STEP_MAX_RAD + 1e-12 for s in result.steps)
    assert angle_deg(result.T_base_grasp[:3, 2], case.reference) > 50 - 35 - 1e-6


def test_yaw_changes_at_most_its_total_limit():
    case = lying_can(28.0, length=0.05)
    result = refine_direction(case.T, case.obj)
    assert abs(result.yaw_rad) <= YAW_TOTAL_MAX_RAD + 1e-12
    assert line_angle_deg(result.T_base_grasp[:3, 0], case.reference) < 28.0 - 15.0  # turned the right way


def test_direction_turns_about_the_contact_centre():
    case = tilted_box(20)
    result = refine_direction(case.T, case.obj)
    centre = (0.0, 0.0, G.contact_center_z_m, 1.0)
    np.testing.assert_allclose(result.T_base_grasp @ centre, case.T @ centre, atol=1e-12)


@pytest.mark.parametrize("yaw_deg", [15.0, -12.0])
def test_a_side_grasp_of_a_lying_cylinder_gets_its_yaw_aligned(yaw_deg):
    # The rules pick the smaller candidate where the two sides disagree (eq. 6.16 case 3), so the
    # yaw converges over the iterations rather than in one step.
    case = lying_can(yaw_deg)
    result = refine_direction(case.T, case.obj)
    before = line_angle_deg(case.T[:3, 0], case.reference)
    after = line_angle_deg(result.T_base_grasp[:3, 0], case.reference)
    assert before == pytest.approx(abs(yaw_deg))
    assert after < min(6.0, before / 2)
    assert angle_deg(result.T_base_grasp[:3, 1], case.T[:3, 1]) < 1e-6  # a pure yaw: y_G stays


@pytest.mark.parametrize("yaw_deg", [10.0, -14.0])
def test_a_side_grasp_of_a_box_gets_its_yaw_aligned(yaw_deg):
    case = upright_box_side(yaw_deg)
    result = refine_direction(case.T, case.obj)
    assert angle_deg(result.T_base_grasp[:3, 2], case.reference) < 3.0


@pytest.mark.parametrize("case", [upright_cylinder_side(), box_top_down(), box_top_down(yaw_deg=20, seed=3)],
                         ids=["upright-cylinder-side", "box-top-down", "yawed-box-top-down"])
def test_a_well_aligned_grasp_keeps_its_direction(case):
    result = refine_direction(case.T, case.obj)
    assert angle_deg(result.T_base_grasp[:3, 2], case.T[:3, 2]) < 3.0


def test_no_surface_data_keeps_the_pose():
    case = box_top_down()
    T = case.T.copy()
    T[:3, 3] += (0.0, 0.2, 0.0)  # beside the object: nothing in the ROI
    result = refine_direction(T, case.obj)
    assert result.no_surface_data
    assert result.steps[0].approach == NO_SURFACE
    np.testing.assert_array_equal(result.T_base_grasp, T)

"""Coarse projection adjustment, sec. 6.2: roll, x and y (eqs. 6.17-6.20)."""
from __future__ import annotations

import numpy as np
import pytest

from services.refine.refinement.coarse import adjust, primary_contacts, roll_change, y_change
from services.refine.refinement.geometry import to_frame
from services.refine.refinement.pipeline import _obstacles

from tests.refine.refinement_scenes import G, box_top_down, line_angle_deg


def _roll_deg(T: np.ndarray) -> float:
    """Roll of a top-down grasp: angle of x_G from base x, degrees in (-90, 90]."""
    a = np.degrees(np.arctan2(T[1, 0], T[0, 0]))
    return (a + 90) % 180 - 90


def _region(case):
    P = to_frame(case.T, case.obj)
    return P[G.grasp_region().contains(P)]


@pytest.mark.parametrize("box_yaw_deg", [10.0, -12.0, 25.0, -33.0])
def test_roll_makes_the_fingers_parallel_to_the_contact_faces(box_yaw_deg):
    case = box_top_down(yaw_deg=box_yaw_deg, tips_below_top_m=0.03)
    result = adjust(case.T, case.obj, np.zeros((0, 3)))
    # the box's x faces have normal (cos yaw, sin yaw): the closing direction should be along it
    normal = np.array([np.cos(np.radians(box_yaw_deg)), np.sin(np.radians(box_yaw_deg)), 0.0])
    assert line_angle_deg(result.T_base_grasp[:3, 0], normal) < 2.0
    assert all(result.roll_from_surfaces)


def test_the_primary_contacts_vector_turns_the_wrong_way_on_a_face_wider_than_the_finger():
    """Why the roll comes from the contact surfaces (coarse.py): with the faces wider than the 22 mm
    finger, the two nearest points are at opposite ends of the finger strip."""
    case = box_top_down(yaw_deg=10.0, tips_below_top_m=0.03)
    P = _region(case)
    left, right = primary_contacts(P)
    vector_roll = np.arctan2(*(right - left)[[1, 0]])
    surface_roll, from_surfaces = roll_change(P)
    assert from_surfaces
    # G's y is base -y here, so the box's +10 deg is -10 deg in G
    assert np.degrees(surface_roll) == pytest.approx(-10.0, abs=2.0)
    assert np.sign(vector_roll) != np.sign(surface_roll)
    assert abs(np.degrees(vector_roll)) > 5.0


def test_roll_falls_back_to_the_primary_contacts_without_profiles():
    # two lone points: no contact surface has enough bins for a line
    P = np.array([[-0.02, -0.005, 0.01], [0.02, 0.005, 0.01]])
    roll, from_surfaces = roll_change(P)
    assert not from_surfaces
    assert roll == pytest.approx(np.arctan2(0.01, 0.04))


@pytest.mark.parametrize("offset_m", [0.012, -0.015])
def test_x_moves_the_gripper_centre_to_the_object_centre(offset_m):
    case = box_top_down(size=(0.05, 0.05, 0.05), grasp_xy=(0.5 + offset_m, 0.0), tips_below_top_m=0.03)  # x_G = base x
    result = adjust(case.T, case.obj, np.zeros((0, 3)))
    assert result.dx_m == pytest.approx(-offset_m, abs=0.002)
    assert result.T_base_grasp[0, 3] == pytest.approx(0.5, abs=0.002)
    left, right = result.primary_contacts_G
    assert (left[0] + right[0]) / 2 == pytest.approx(0.0, abs=1e-9)


def test_y_moves_away_from_a_neighbour_in_the_collision_boxes():
    # A tall box 5 mm beside the target along base +y (G's -y): the housing reaches over it.
    case = box_top_down(size=(0.05, 0.04, 0.05), tips_below_top_m=0.03,
                        neighbours=(((0.05, 0.05, 0.14), (0.5, 0.02 + 0.005 + 0.025)),))
    obstacles = _obstacles(case.scene, case.obj)
    result = adjust(case.T, case.obj, obstacles)
    assert result.obstacle_points_before > 0
    assert result.obstacle_points_after == 0
    assert result.dy_m > 0  # G's +y is base -y: away from the neighbour
    assert result.T_base_grasp[1, 3] < case.T[1, 3]
    assert abs(result.dy_m) <= 0.01  # no further than needed (the overlap is 5 mm)


def test_y_does_not_move_when_no_shift_helps():
    # fingers in the table: every y shift leaves them there
    case = box_top_down(tips_below_top_m=0.06)
    obstacles = _obstacles(case.scene, case.obj)
    dy, before, after = y_change(to_frame(case.T, obstacles), to_frame(case.T, case.obj))
    assert before > 0
    assert dy == 0.0 and after == before


def test_y_keeps_hold_of_the_object():
    # A small object (10 mm along G's y) and obstacle points in the housing that only a 15 mm shift
    # would clear: the shift may not take more than half the object out of the grasp region.
    case = box_top_down(size=(0.03, 0.01, 0.05), tips_below_top_m=0.03)
    P_obj = to_frame(case.T, case.obj)
    wall_G = np.column_stack([np.zeros(16), np.linspace(0.015, 0.03, 16), np.full(16, -0.05)])  # in the housing
    dy, before, after = y_change(wall_G, P_obj)
    assert before == 16
    region = G.grasp_region()
    held_before = region.contains(P_obj).sum()
    assert region.contains(P_obj - (0.0, dy, 0.0)).sum() >= 0.5 * held_before
    assert after > 0  # clearing all of them would have let go


def test_no_object_in_the_grasp_region_keeps_roll_and_x():
    case = box_top_down(tips_below_top_m=-0.03)  # fingertips above the object
    result = adjust(case.T, case.obj, np.zeros((0, 3)))
    assert result.no_grasp_region_points
    np.testing.assert_array_equal(result.T_base_grasp, case.T)

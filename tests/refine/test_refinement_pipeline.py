"""The whole refinement (chapter 6) as one call, on synthetic scenes: the issue's behaviours."""
from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.refine.refinement import (
    STAGES,
    CameraMask,
    KeptInitial,
    RefinementInputError,
    RefinementWarning,
    collision_points,
    default_top_down_grasp,
    refine_grasp,
)
from services.refine.refinement import synthetic as S
from services.refine.refinement.params import DEFAULT_PARAMS, MIN_OBJECT_POINTS
from tests.refine.refinement_scenes import (
    G,
    angle_deg,
    box_top_down,
    cup_on_table,
    fingertip_z,
    line_angle_deg,
    lying_can,
    palm_z,
    tilted_box,
)

DEPTH_CLEARANCE_M, SCORE_THRESHOLD = DEFAULT_PARAMS.depth_clearance_m, DEFAULT_PARAMS.score_threshold

W = RefinementWarning


def _score(report) -> float:
    return 0.0 if report is None else report.score


def test_the_result_holds_every_stage_quality_warnings_and_timings():
    case = box_top_down(yaw_deg=12, grasp_xy=(0.51, 0.006), tips_below_top_m=0.0)
    r = refine_grasp(case.T, case.obj, case.scene)
    assert tuple(r.stage_poses) == STAGES
    np.testing.assert_array_equal(r.stage_poses["initial"], case.T)
    np.testing.assert_array_equal(r.stage_poses["final"], r.T_base_refined)
    for T in r.stage_poses.values():
        np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
    assert set(r.timings_s) >= {"direction", "coarse", "depth", "silhouette", "finetune", "final_tuning", "total"}
    assert all(t >= 0 for t in r.timings_s.values())
    assert r.quality_after is not None and set(r.quality_after.features) == {"D_t", "R_r_deg", "S_a_deg", "S_f_px"}
    assert all(isinstance(w, RefinementWarning) for w in r.warnings)
    doc = json.loads(json.dumps(r.to_dict(), allow_nan=False))
    assert doc["stage_poses"]["final"] == r.T_base_refined.tolist()
    assert doc["quality_after"]["score"] == pytest.approx(r.quality_after.score)


def test_a_tilted_face_gets_the_pitch_turned_towards_its_normal():
    case = tilted_box(20)
    r = refine_grasp(case.T, case.obj, case.scene)
    assert angle_deg(r.T_base_refined[:3, 2], case.reference) < 4.0
    assert _score(r.quality_after) > SCORE_THRESHOLD


def test_a_cylinder_side_grasp_gets_its_yaw_aligned():
    case = lying_can(15)
    r = refine_grasp(case.T, case.obj, case.scene)
    assert line_angle_deg(r.T_base_refined[:3, 0], case.reference) < 3.0
    assert angle_deg(r.T_base_refined[:3, 2], case.T[:3, 2]) < 16.0
    assert r.collision_points == 0


def test_a_too_shallow_grasp_is_deepened():
    case = box_top_down(size=(0.04, 0.05, 0.05), tips_below_top_m=-0.02)  # d_gd passes its middle
    r = refine_grasp(case.T, case.obj, case.scene)
    top = case.obj[:, 2].max()
    assert fingertip_z(r.T_base_refined) == pytest.approx(top - G.desired_grasp_depth_m, abs=0.003)
    assert r.quality_before is None  # nothing between palm and fingertips to score
    assert _score(r.quality_after) > SCORE_THRESHOLD
    assert W.SHALLOW_GRASP not in r.warnings


def test_a_grasp_whose_palm_would_hit_the_object_is_raised():
    case = box_top_down(size=(0.04, 0.05, 0.12), tips_below_top_m=G.finger_length_m + 0.01)
    top = case.obj[:, 2].max()
    assert collision_points(case.T, case.obj) > 0
    r = refine_grasp(case.T, case.obj, case.scene)
    assert palm_z(r.T_base_refined) > top + 0.02
    assert fingertip_z(r.T_base_refined) == pytest.approx(top - G.desired_grasp_depth_m, abs=0.003)
    assert r.collision_points == 0 and W.COLLISION not in r.warnings


def test_a_grasp_beside_a_neighbouring_object_is_moved_away_from_it():
    neighbour = ((0.05, 0.05, 0.14), (0.5, 0.02 + 0.005 + 0.025))  # tall, 5 mm beside, base +y
    case = box_top_down(size=(0.05, 0.04, 0.05), tips_below_top_m=0.03, neighbours=(neighbour,))
    assert collision_points(case.T, case.scene) > 0
    r = refine_grasp(case.T, case.obj, case.scene)
    assert r.collision_points == 0
    assert r.T_base_refined[1, 3] < case.T[1, 3] - 0.002  # away from the neighbour
    assert W.COLLISION not in r.warnings


def test_a_pose_off_the_objects_centre_moves_onto_the_skeleton_and_its_score_rises():
    # a 30 x 120 mm bar; the grasp at its end, the fingers hanging half over it
    case = box_top_down(size=(0.03, 0.12, 0.04), grasp_xy=(0.5, 0.06), tips_below_top_m=0.03)
    r = refine_grasp(case.T, case.obj, case.scene)
    assert _score(r.quality_after) > _score(r.quality_before) + 0.1
    assert r.finetune is not None and r.finetune.iterations > 0
    # on the bar's centre line (its skeleton), inside its end
    assert abs(r.T_base_refined[0, 3] - 0.5) < 0.003
    assert r.T_base_refined[1, 3] < 0.06 - G.finger_width_m / 2 + 0.003


def _thin(name: str):
    if name == "phone":
        inside = S.rectangle_footprint((0.51, 0.02), (0.075, 0.035), np.radians(30))
        return inside, 0.008, np.array([np.cos(np.radians(30)), np.sin(np.radians(30)), 0.0])
    inside = S.spoon_footprint((0.49, -0.01), np.radians(-20))
    return inside, 0.005, np.array([np.cos(np.radians(-20)), np.sin(np.radians(-20)), 0.0])


@pytest.mark.parametrize("name", ["phone", "spoon"])
def test_thin_objects_get_a_top_down_grasp_from_their_silhouette(name):
    inside, height, long_axis = _thin(name)
    obj, scene = S.flat_on_table(inside, height, seed=1)
    camera = S.top_down_camera((0.5, 0.0, 0.45))
    mask = CameraMask(S.camera_mask(inside, height, camera), S.D435_K, camera)
    T0 = default_top_down_grasp(obj, silhouette=mask)
    r = refine_grasp(T0, obj, scene, silhouette=mask)
    T = r.T_base_refined
    assert r.silhouette is not None and r.silhouette.source == "mask"
    assert angle_deg(T[:3, 2], (0.0, 0.0, -1.0)) < 3.0  # top-down
    assert inside(T[:2, 3])  # over the object
    assert DEPTH_CLEARANCE_M - 0.003 < fingertip_z(T) < height  # below its top, above the table
    assert angle_deg(T[:3, 0], long_axis) > 60 and angle_deg(T[:3, 0], -long_axis) > 60  # across it
    assert _score(r.quality_after) > SCORE_THRESHOLD
    assert r.collision_points == 0


@pytest.mark.parametrize("k", range(12))
def test_refinement_never_lowers_the_quality_score_except_to_remove_a_collision(k):
    rng = np.random.default_rng(100 + k)
    size = [(0.06, 0.05, 0.05), (0.03, 0.12, 0.04), (0.07, 0.04, 0.06)][k % 3]
    case = box_top_down(size=size, yaw_deg=rng.uniform(-30, 30), roll_deg=rng.uniform(-30, 30),
                        grasp_xy=(0.5 + rng.uniform(-0.012, 0.012), rng.uniform(-0.012, 0.012)),
                        tips_below_top_m=rng.uniform(0.015, 0.04), seed=k)
    r = refine_grasp(case.T, case.obj, case.scene)
    initial_collides = collision_points(case.T, case.scene) > 0
    assert _score(r.quality_after) >= _score(r.quality_before) - 1e-9 or initial_collides
    assert r.collision_points <= collision_points(case.T, case.scene)


# --- bad input: a typed error, or the pose unchanged with a warning; never a crash ---------------
def _box():
    return box_top_down()


@pytest.mark.parametrize(
    "field, make",
    [
        ("object_points_base", lambda c: np.zeros((0, 3))),
        ("object_points_base", lambda c: c.obj[: MIN_OBJECT_POINTS - 1]),
        ("object_points_base", lambda c: np.full((500, 3), np.nan)),
        ("object_points_base", lambda c: c.obj[:, :2]),
        ("object_points_base", lambda c: c.obj.astype(str)),
        ("object_points_base", lambda c: [[0.0, 1.0, 2.0], [1.0]]),
        ("object_points_base", lambda c: c.obj * 1000.0),  # millimetres
    ],
)
def test_a_bad_object_cloud_is_a_typed_error(field, make):
    case = _box()
    with pytest.raises(RefinementInputError) as info:
        refine_grasp(case.T, make(case), case.scene)
    assert info.value.field == field
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    "make",
    [
        lambda T: T[:3, :3],
        lambda T: np.where(np.eye(4, dtype=bool), np.nan, T),
        lambda T: T @ np.diag([1.0, 1.0, 2.0, 1.0]),  # not a rotation
        lambda T: T @ np.diag([1.0, 1.0, -1.0, 1.0]),  # a reflection
        lambda T: np.vstack([T[:3], [0.0, 0.0, 1.0, 1.0]]),
        lambda T: np.vstack([np.hstack([T[:3, :3], T[:3, 3:] * 1000.0]), T[3:]]),  # millimetres
    ],
)
def test_a_bad_pose_is_a_typed_error(make):
    case = _box()
    with pytest.raises(RefinementInputError) as info:
        refine_grasp(make(case.T), case.obj, case.scene)
    assert info.value.field == "T_base_grasp"


def test_a_bad_scene_or_mask_is_a_typed_error():
    case = _box()
    with pytest.raises(RefinementInputError) as info:
        refine_grasp(case.T, case.obj, case.scene[:, :2])
    assert info.value.field == "scene_points_base"
    camera = S.top_down_camera()
    for mask, field in [
        (CameraMask(np.zeros((480, 640), bool), S.D435_K, camera), "silhouette.mask"),
        (CameraMask(np.ones((480, 640), bool), np.eye(3) * 0, camera), "silhouette.K"),
        (CameraMask(np.ones((480, 640), bool), S.D435_K, camera[:3]), "silhouette.T_base_cam"),
        (np.ones((480, 640), bool), "silhouette"),
    ]:
        with pytest.raises(RefinementInputError) as info:
            refine_grasp(case.T, case.obj, case.scene, silhouette=mask)
        assert info.value.field == field


def test_a_cloud_far_from_the_grasp_leaves_the_pose_unchanged_with_a_warning():
    case = _box()
    r = refine_grasp(case.T, case.obj + (0.0, 0.5, 0.0), case.scene)
    assert r.warnings == (W.FAR_FROM_OBJECT,)
    np.testing.assert_array_equal(r.T_base_refined, case.T)
    assert r.quality_before is None and r.quality_after is None
    assert json.loads(json.dumps(r.to_dict(), allow_nan=False))["warnings"] == ["far_from_object"]


def test_non_finite_rows_are_dropped_with_a_warning():
    case = _box()
    obj = case.obj.copy()
    obj[::7] = np.nan
    scene = case.scene.copy()
    scene[::5, 2] = np.inf
    r = refine_grasp(case.T, obj, scene)
    assert W.NON_FINITE_POINTS in r.warnings
    assert _score(r.quality_after) > SCORE_THRESHOLD


@pytest.mark.parametrize(
    "make",
    [
        lambda rng: np.array([0.5, 0.0, 0.03]) + rng.normal(0, 0.0003, (1000, 3)),  # a 1 mm speck
        lambda rng: np.column_stack([np.full(300, 0.5), np.linspace(-0.03, 0.03, 300), np.full(300, 0.03)]),  # a line
        lambda rng: np.column_stack([rng.uniform(0.47, 0.53, 500), rng.uniform(-0.03, 0.03, 500), np.full(500, 0.03)]),  # a plane
        lambda rng: np.tile([0.5, 0.0, 0.03], (50, 1)),  # one point, repeated
    ],
    ids=["speck", "line", "plane", "one-point"],
)
def test_degenerate_clouds_refine_without_crashing(make):
    obj = make(np.random.default_rng(0))
    T = S.top_down((0.5, 0.0, 0.03 + 0.01 + G.fingertip_z_m))
    r = refine_grasp(T, obj, S.table(np.random.default_rng(1)))
    assert np.isfinite(r.T_base_refined).all()
    np.testing.assert_allclose(r.T_base_refined[:3, :3].T @ r.T_base_refined[:3, :3], np.eye(3), atol=1e-9)


def test_an_empty_scene_is_allowed():
    case = _box()
    for scene in (None, np.zeros((0, 3)), []):
        r = refine_grasp(case.T, case.obj, scene)
        assert _score(r.quality_after) > SCORE_THRESHOLD


def test_the_default_top_down_grasp_points_down_over_the_object():
    case = box_top_down(size=(0.08, 0.04, 0.05), yaw_deg=20)
    T = default_top_down_grasp(case.obj)
    np.testing.assert_allclose(T[:3, 2], (0.0, 0.0, -1.0))
    np.testing.assert_allclose(T[:2, 3], (0.5, 0.0), atol=0.005)
    assert fingertip_z(T) == pytest.approx(case.obj[:, 2].max() - G.desired_grasp_depth_m)
    short_axis = (-np.sin(np.radians(20)), np.cos(np.radians(20)), 0.0)
    assert line_angle_deg(T[:3, 0], short_axis) < 5.0  # closing across the narrow side
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    r = refine_grasp(None, case.obj, case.scene)  # None means this default
    np.testing.assert_allclose(r.stage_poses["initial"], T)
    with pytest.raises(RefinementInputError):
        default_top_down_grasp(np.zeros((3, 3)))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(10, 300),
    log_scale=st.floats(-4, -1),
    offset=st.tuples(*[st.floats(-0.08, 0.08)] * 3),
    quaternion=st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1),
    flat=st.booleans(),
    with_scene=st.booleans(),
    seed=st.integers(0, 2**16),
)
def test_random_clouds_and_poses_never_crash(n, log_scale, offset, quaternion, flat, with_scene, seed):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    centre = np.array([0.5, 0.0, 0.05])
    obj = centre + rng.normal(0.0, 10**log_scale, (n, 3)) * ((1.0, 1.0, 0.01) if flat else 1.0)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(quaternion).as_matrix()
    T[:3, 3] = centre + offset
    scene = np.concatenate([S.table(rng, spacing_m=0.01), obj]) if with_scene else None
    try:
        r = refine_grasp(T, obj, scene)
    except RefinementInputError:
        return
    R = r.T_base_refined
    assert np.isfinite(R).all()
    np.testing.assert_allclose(R[:3, :3].T @ R[:3, :3], np.eye(3), atol=1e-9)
    assert tuple(r.stage_poses) == STAGES


def test_the_approach_sweep_counts_what_the_gripper_passes_on_its_way_in():
    # A neighbour's overhang 5 cm behind the +x finger's path (beside the housing): no collision at
    # the pose, one on the straight approach (the detector's swept check, services/core/collision.py).
    case = box_top_down(size=(0.05, 0.04, 0.05), tips_below_top_m=0.03)
    T = case.T
    outer_x = G.stroke_m / 2 + G.finger_thickness_m - 0.002
    behind_G = np.column_stack([np.full(20, outer_x), np.linspace(-0.01, 0.01, 20),
                                np.full(20, -G.palm_z_m - 0.05)])
    overhang = behind_G @ T[:3, :3].T + T[:3, 3]
    assert collision_points(T, overhang) == 0
    assert collision_points(T, overhang, sweep_m=0.1) == 20
    scene = np.concatenate([case.scene, overhang])
    at_pose = refine_grasp(T, case.obj, scene, approach_sweep_m=0.0)
    swept = refine_grasp(T, case.obj, scene)                 # the default: the arm's pre-grasp distance
    assert at_pose.collision_points == 0 and W.COLLISION not in at_pose.warnings
    assert swept.collision_points == 20 and W.COLLISION in swept.warnings   # no stage's approach is clear
    with pytest.raises(RefinementInputError, match="approach_sweep_m"):
        refine_grasp(T, case.obj, scene, approach_sweep_m=-0.1)


# --- issue 13: unusable data keeps the initial grasp (defect 5), cups are grasped whole (defect 6) --
@pytest.mark.parametrize("n_points", [54, 99])
def test_a_fragment_of_an_object_keeps_the_initial_grasp_and_says_why(n_points):
    # d36a15a moved such grasps by up to 7 cm, onto nothing (no_surface_data, shallow_grasp, ...)
    case = box_top_down(size=(0.04, 0.05, 0.05), tips_below_top_m=0.02)
    fragment = case.obj[np.random.default_rng(0).choice(len(case.obj), n_points, replace=False)]
    r = refine_grasp(case.T, fragment, case.scene)
    assert r.kept_initial == KeptInitial.TOO_FEW_OBJECT_POINTS
    np.testing.assert_array_equal(r.T_base_refined, case.T)
    assert all(np.array_equal(T, case.T) for T in r.stage_poses.values())
    assert json.loads(json.dumps(r.to_dict(), allow_nan=False))["kept_initial"] == "too_few_object_points"


def test_a_cloud_that_shows_nothing_around_the_grasp_keeps_it():
    # The object's far end only (a 54-point patch was what the issue saw): enough points, none where
    # sec. 6.1 looks for the approach and contact surfaces.
    case = box_top_down(size=(0.04, 0.2, 0.05), tips_below_top_m=0.02)
    far_end = case.obj[case.obj[:, 1] > 0.07]
    assert len(far_end) >= DEFAULT_PARAMS.min_refinable_points
    r = refine_grasp(case.T, far_end, case.scene)
    assert r.kept_initial == KeptInitial.NO_SURFACE_DATA and W.NO_SURFACE_DATA in r.warnings
    np.testing.assert_array_equal(r.T_base_refined, case.T)
    assert r.quality_after == r.quality_before


def test_a_well_seen_object_is_refined_not_kept():
    case = box_top_down(yaw_deg=12, grasp_xy=(0.51, 0.006), tips_below_top_m=0.0)
    r = refine_grasp(case.T, case.obj, case.scene)
    assert r.kept_initial is None and r.to_dict()["kept_initial"] is None


@pytest.mark.parametrize("offset, roll_deg", [((0.02, 0.0), 0), ((0.02, 0.0), 90), ((0.015, 0.015), 40),
                                              ((-0.025, 0.0), 0), ((0.0, -0.025), 40), ((0.0, 0.02), 0)])
def test_a_cup_is_grasped_across_not_pinched_by_its_wall(offset, roll_deg):
    # d36a15a refined every one of these onto the 3 mm wall (centre 35 mm off the cup's axis, one
    # finger inside the cup): the pinch tilted and dragged the cup in the simulated world.
    obj, scene = cup_on_table(radius_m=0.037, wall_m=0.003)
    r_ = np.radians(roll_deg)
    T = S.top_down((0.5 + offset[0], offset[1], 0.09 - 0.02 + G.fingertip_z_m), closing_xy=(np.cos(r_), np.sin(r_)))
    r = refine_grasp(T, obj, scene)
    assert np.hypot(*(r.T_base_refined[:2, 3] - (0.5, 0.0))) < 0.006      # across the cup, centred
    assert _score(r.quality_after) > SCORE_THRESHOLD and r.collision_points == 0


def test_a_wall_pinch_is_told_from_a_thin_part_with_room_on_both_sides():
    from services.refine.refinement.finetune import evaluate, opening, wall_pinches
    from services.refine.refinement.silhouette import Silhouette

    ring = np.zeros((241, 241), bool)
    v, u = np.mgrid[:241, :241]
    radius = np.hypot(u - 120, v - 120)
    ring[(radius >= 40) & (radius <= 52)] = True                   # a 10 mm wall (0.81 mm pixels), 85 mm across
    bar = np.zeros_like(ring)
    bar[:, 114:127] = True                                         # a 10 mm bar, free on both sides
    px = 0.5 / 615.0
    T = np.eye(4)
    assert 13 * px < G.min_pinched_wall_m
    on_wall, on_bar, across = [[166.0, 120.0, 0.0]], [[120.0, 120.0, 0.0]], [[120.0, 120.0, 0.0]]
    for mask, pose, expected in ((ring, on_wall, True), (bar, on_bar, False), (ring, across, False)):
        sil = Silhouette(mask, T, px, "cloud")
        q = evaluate(sil, np.array(pose))
        assert bool(wall_pinches(sil, q, opening(sil))[0]) is expected

"""The support under the object is its fitted plane (refinement/support.py): the depth stops the
gripper a clearance above the plane, not above the highest noisy table point (issue 13, defect 4),
the table the camera did not see counts as well, and a pose dipping into it backs off."""
from __future__ import annotations

import numpy as np

from services.core.gripper import GRIPPER
from services.refine.refinement import CameraMask, default_top_down_grasp, refine_grasp, synthetic
from services.refine.refinement.params import DEFAULT_PARAMS, SUPPORT_DISTANCE_M
from services.refine.refinement.support import below_support_m, depth_to_support_m, object_support, off_support
from tests.refine.refinement_scenes import fingertip_z

SUPPORT_TOLERANCE_M = DEFAULT_PARAMS.support_tolerance_m
CLEARANCE_M = DEFAULT_PARAMS.support_clearance_m
TABLE_NOISE_M = 0.001  # a D435 about 0.5 m above the table


def spoon_scene(seed: int, handle_m: float = 0.003, noise_m: float = TABLE_NOISE_M):
    """A spoon whose handle is ``handle_m`` thick on a noisy table, seen from above: (object cloud,
    scene cloud, segmentation mask, footprint)."""
    rng = np.random.default_rng(seed)
    inside = synthetic.spoon_footprint((0.49, -0.01), np.radians(-20), handle=(0.12, 0.012), bowl=(0.06, 0.04))
    obj = synthetic.flat_object(inside, handle_m, rng, noise_m=noise_m)
    table = synthetic.table(rng, noise_m=noise_m)
    camera = synthetic.top_down_camera((0.5, 0.0, 0.45))
    mask = CameraMask(synthetic.camera_mask(inside, handle_m, camera), synthetic.D435_K, camera)
    return obj, np.concatenate([table[~inside(table[:, :2])], obj]), mask, inside


def test_the_table_points_are_the_plane_and_what_stands_on_it_is_not():
    obj, scene = synthetic.box_on_table(seed=1, neighbours=(((0.03, 0.03, 0.02), (0.5, 0.08)),))
    plane = object_support(scene, obj)
    assert plane is not None and plane.normal[2] > 0.999 and abs(plane.offset_m) < 2e-4  # z = 0 to 0.2 mm
    rest = off_support(scene, plane)
    assert rest[:, 2].min() > SUPPORT_DISTANCE_M - 2e-4           # no table point is left ...
    assert np.all(np.isin(scene[scene[:, 2] > 0.01], rest).all(axis=1))   # ... and the boxes above it are
    assert len(off_support(scene, None)) == len(scene)


def test_the_depth_limit_of_the_support_keeps_the_lowest_box_its_clearance_above_the_plane():
    obj, scene = synthetic.box_on_table(seed=1)
    plane = object_support(scene, obj)
    T = synthetic.top_down((0.5, 0.0, 0.05 + GRIPPER.fingertip_z_m))           # tips at the box's top
    dz = depth_to_support_m(T, plane, CLEARANCE_M)
    lowered = T.copy()
    lowered[:3, 3] += dz * T[:3, 2]
    table_z = -plane.offset_m / plane.normal[2]                               # the plane under the pose
    assert abs(fingertip_z(lowered) - (table_z + CLEARANCE_M)) < 2e-4        # the plane is level to 0.01 deg
    side = synthetic.side((0.45, 0.0, 0.08))                                  # a level approach never descends
    assert depth_to_support_m(side, plane, CLEARANCE_M) == np.inf
    assert depth_to_support_m(T, None, CLEARANCE_M) == np.inf


def test_a_3mm_spoon_handle_is_reached_through_the_noise_of_the_table():
    # Before (d36a15a) the fingertips stopped 2 mm over the highest noisy table point beside the
    # fingers, 4-5 mm up, over the 3 mm handle. Now 1 mm over the fitted plane, whatever the noise.
    for seed in range(3):
        obj, scene, mask, inside = spoon_scene(seed)
        assert np.max(scene[~inside(scene[:, :2]), 2]) > 0.003          # noisy table points stick up past the handle
        r = refine_grasp(default_top_down_grasp(obj, silhouette=mask), obj, scene, silhouette=mask)
        T = r.T_base_refined
        assert inside(T[:2, 3]), seed                                    # over the spoon
        tip = fingertip_z(T)
        assert CLEARANCE_M - 0.0005 < tip < 0.002, (seed, tip)          # at least 1 mm of the handle between the pads
        assert "collision" not in r.warnings and below_support_m(T, object_support(scene, obj)) == 0.0


def test_the_table_the_camera_did_not_see_still_stops_the_fingers():
    # No table point within 3 cm of a 15 mm box (its shadow): the plane is there all the same.
    obj, scene = synthetic.box_on_table(seed=2, size_m=(0.05, 0.04, 0.015))
    lo, hi = obj[:, :2].min(axis=0) - 0.03, obj[:, :2].max(axis=0) + 0.03
    shadow = (scene[:, 2] < 0.004) & np.all((scene[:, :2] > lo) & (scene[:, :2] < hi), axis=1)
    scene = scene[~shadow]
    T = synthetic.top_down((0.5, 0.0, 0.015 + GRIPPER.fingertip_z_m), closing_xy=(0.0, 1.0))
    r = refine_grasp(T, obj, scene)
    assert r.depth is not None and r.depth.limited
    assert abs(fingertip_z(r.stage_poses["depth"]) - CLEARANCE_M) < 0.0005
    assert below_support_m(r.T_base_refined, object_support(scene, obj)) <= SUPPORT_TOLERANCE_M


def test_a_refined_pose_that_dips_into_the_support_backs_off_to_a_clear_stage():
    # A 15 mm box across its 40 mm side: the depth stage stops the fingertips at the table, the
    # finetuning then turns the pose in its plane, and a pose that went under the support is
    # replaced by the latest clear stage.
    obj, scene = synthetic.box_on_table(seed=3, size_m=(0.05, 0.04, 0.015))
    support = object_support(scene, obj)
    assert support is not None and abs(support.normal[2]) > 0.99
    T = synthetic.top_down((0.5, 0.0, 0.015 + GRIPPER.fingertip_z_m), closing_xy=(0.0, 1.0))
    result = refine_grasp(T, obj, scene)
    assert "collision" not in result.warnings
    assert below_support_m(result.T_base_refined, support) <= SUPPORT_TOLERANCE_M
    for stage in ("finetune", "final"):
        if below_support_m(result.stage_poses[stage], support) > SUPPORT_TOLERANCE_M:
            assert "backed_off" in result.warnings

"""The table the camera cannot see is filled in (refinement/support.py), so that a finger cannot be
refined into it: only where no table was observed, on the fitted plane, and only under a support."""
from __future__ import annotations

import numpy as np

from services.core.gripper import GRIPPER
from services.refine.refinement import refine_grasp, synthetic
from services.refine.refinement.params import DEFAULT_PARAMS, SUPPORT_FILL_MARGIN_M, SUPPORT_FILL_SPACING_M
from services.refine.refinement.support import below_support_m, hidden_support_points, object_support

SUPPORT_TOLERANCE_M = DEFAULT_PARAMS.support_tolerance_m


def filled_in(scene: np.ndarray, obj: np.ndarray) -> np.ndarray:
    return hidden_support_points(scene, obj, object_support(scene, obj))


def shadowed(scene: np.ndarray, obj: np.ndarray, margin_m: float) -> np.ndarray:
    """The scene without the table within ``margin_m`` of the object's footprint (the camera's shadow)."""
    lo, hi = obj[:, :2].min(axis=0) - margin_m, obj[:, :2].max(axis=0) + margin_m
    table = scene[:, 2] < 0.004
    near = np.all((scene[:, :2] > lo) & (scene[:, :2] < hi), axis=1)
    return scene[~(table & near)]


def test_the_hidden_table_is_filled_in_on_its_plane_and_only_there():
    obj, scene = synthetic.box_on_table(seed=1)
    scene = shadowed(scene, obj, 0.03)
    filled = filled_in(scene, obj)
    assert len(filled) > 100
    assert np.abs(filled[:, 2]).max() < 0.002                         # on the table (z = 0, 1 mm noise)
    lo, hi = obj[:, :2].min(axis=0), obj[:, :2].max(axis=0)
    reach = SUPPORT_FILL_MARGIN_M + SUPPORT_FILL_SPACING_M         # the grid's last cell may end past the margin
    assert np.all((filled[:, :2] >= lo - reach) & (filled[:, :2] <= hi + reach))
    # Under the box and in its shadow, not where the table was seen; most of the shadow is covered.
    inside_shadow = np.all((filled[:, :2] > lo - 0.03) & (filled[:, :2] < hi + 0.03), axis=1)
    assert inside_shadow.mean() > 0.95
    shadow_cells = np.prod(hi - lo + 0.06) / SUPPORT_FILL_SPACING_M ** 2
    assert len(filled) > 0.6 * shadow_cells, (len(filled), shadow_cells)


def test_nothing_is_filled_without_a_support_under_the_object():
    obj, scene = synthetic.box_on_table(seed=1)
    no_table = scene[scene[:, 2] > 0.004]
    assert len(filled_in(no_table, obj)) == 0
    lifted = obj + (0.0, 0.0, -0.2)                                   # the "object" below the plane
    assert len(filled_in(scene, lifted)) == 0
    assert len(filled_in(np.zeros((0, 3)), obj)) == 0


def test_a_refined_pose_that_dips_into_the_support_backs_off_to_a_clear_stage():
    # A 15 mm box: the depth stage stops the fingertips at the table, the finetuning then tilts
    # the pose 3 mm into it (measured); the depth stage's pose is returned instead.
    obj, scene = synthetic.box_on_table(seed=3, size_m=(0.05, 0.04, 0.015))
    support = object_support(scene, obj)
    assert support is not None and abs(support.normal[2]) > 0.99
    T = synthetic.top_down((0.5, 0.0, 0.015 + GRIPPER.fingertip_z_m), closing_xy=(0.0, 1.0))
    result = refine_grasp(T, obj, scene)
    assert "backed_off" in result.warnings and "collision" not in result.warnings
    assert below_support_m(result.stage_poses["finetune"], support) > SUPPORT_TOLERANCE_M
    assert below_support_m(result.T_base_refined, support) <= SUPPORT_TOLERANCE_M
    np.testing.assert_array_equal(result.T_base_refined, result.stage_poses["depth"])

"""Defect 8 of issue 13: a cube alone at the table centre, right under both top-down view poses,
is fused as its top face only (the sim measured a 5-7 mm thick slab of points). The refinement
took that slab for the whole object: the roll turned the closing direction vertical across the
slab, the depth stopped 3 cm past its front edge, and the lower finger, swept in along the
approach, went through the cube's unseen side: the gripper pushed the cube away and closed on
nothing. The sides the camera cannot see are filled in now (refinement/support.py,
``hidden_object_points``), as the detector's height map does."""
from __future__ import annotations

import numpy as np
import pytest

from services.core.gripper import GRIPPER
from services.refine.refinement import refine_grasp, synthetic
from services.refine.refinement.pipeline import collision_points
from services.refine.refinement.support import hidden_object_points, object_support

CUBE_M = 0.06
CENTRE_XY = (0.5, 0.0)
SWEEP_M = 0.1  # the arm's pre-grasp distance: the boxes are swept along the approach from there


def top_face_only(seed: int = 0, seen_below_top_m: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(object cloud, scene cloud, the true cube's surface) of a cube seen from above: its top face
    and the top ``seen_below_top_m`` of its sides."""
    rng = np.random.default_rng(seed)
    T_cube = synthetic.pose((*CENTRE_XY, CUBE_M / 2))
    surface = synthetic.box((CUBE_M,) * 3, T_cube, rng, noise_m=0.0)
    seen = surface[:, 2] > CUBE_M - seen_below_top_m - 1e-6
    top = surface[seen] + rng.normal(0.0, synthetic.NOISE_M, (int(seen.sum()), 3))
    scene = np.concatenate([synthetic.table(rng, CENTRE_XY, hidden_by=[surface]), top])
    return top, scene, surface


def detected_side_grasp() -> np.ndarray:
    """The detector's grasp of the failing picks (hitl pick, seed 0): approaching along +x of B,
    15 deg below horizontal, closing along y across the cube, 4 cm above the table."""
    z = np.array([np.cos(np.radians(15)), 0.0, -np.sin(np.radians(15))])
    x = np.array([0.0, 1.0, 0.0])
    return synthetic.pose((0.4935, 0.0, 0.043), np.column_stack([x, np.cross(z, x), z]))


def test_the_unseen_sides_of_a_box_seen_from_above_are_filled_in_down_to_the_support():
    top, scene, _ = top_face_only()
    walls = hidden_object_points(top, object_support(scene, top))
    lo, hi = top[:, :2].min(axis=0), top[:, :2].max(axis=0)
    for axis in (0, 1):
        for end in (lo[axis], hi[axis]):
            side = walls[np.abs(walls[:, axis] - end) < 0.004]
            assert side[:, 2].min() < 0.005 and side[:, 2].max() > CUBE_M - 0.005   # from the table up to the top
    assert walls[:, 2].min() > -0.002                                           # never below the support
    inside = np.all((walls[:, :2] > lo + 0.006) & (walls[:, :2] < hi - 0.006), axis=1)
    assert not inside.any()                                                     # walls only, no interior


@pytest.mark.parametrize("seen_below_top_m", [0.0, 0.01])
@pytest.mark.parametrize("seed", [0, 1])
def test_a_side_grasp_of_a_box_seen_only_from_above_does_not_go_through_its_unseen_side(seed, seen_below_top_m):
    top, scene, surface = top_face_only(seed, seen_below_top_m)
    result = refine_grasp(detected_side_grasp(), top, scene, approach_sweep_m=SWEEP_M)
    T = result.T_base_refined
    # The fingers close across the cube, not across the seen slab (top and the table beneath it).
    assert abs(T[2, 0]) < np.sin(np.radians(30)), T[:3, 0]
    # Nothing of the real cube is in the finger, housing or forearm boxes on the way in ...
    assert collision_points(T, surface, GRIPPER, SWEEP_M) == 0
    # ... and the cube lies between the fingers.
    P = (surface - T[:3, 3]) @ T[:3, :3]
    assert GRIPPER.grasp_region().contains(P).sum() > 100

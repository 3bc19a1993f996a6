"""The fusion's crop under a tall object clicked on its top (issue 13's sec. 8.3 run: a scanned
cracker box, a chips can and a bottle, 21-24 cm tall, lost the table from the fused cloud on path a,
and the support fit under the click then took the object's own top face or found no plane)."""
from __future__ import annotations

import numpy as np
import pytest

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from services.core.support import UP_BASE, fit_support_plane
from services.sim.evaluation import look_at
from services.sim.world import TABLE_TOP_Z_M, SimWorld
from services.vision.fusion import DEFAULT_FUSION, fuse_views
from services.vision.object_cloud import SUPPORT_DISTANCE_M, object_points_near

VIEW_OFFSETS_M = [(-0.12, -0.1, 0.45), (-0.12, 0.12, 0.42)]   # two views from above, beside the object


@pytest.fixture(scope="module")
def tall_bottle():
    """Two views of a bottle (about 23 cm tall with its neck) alone on the table, and the point the user
    clicks: the top of its cap, as a top-down view sees it."""
    with SimWorld() as world:
        truth = world.reset(3, ["bottle"])
        frames, masks = [], []
        for dx, dy, dz in VIEW_OFFSETS_M:
            xy = truth[0].T_base_obj[:2, 3]
            world.move_to(look_at((xy[0] + dx, xy[1] + dy, TABLE_TOP_Z_M + dz), (*xy, TABLE_TOP_Z_M + 0.1),
                                  world.T_gripper_cam), speed_mps=0.5)
            assert world.run_until_idle()
            (frame,), (ids,) = world.capture_with_ids(1)
            frames.append(frame)
            masks.append(ids == 1)
    points = frames[0].points_base(masks[0])
    top = points[np.argmax(points[:, 2])]
    assert top[2] - TABLE_TOP_Z_M > 0.2                  # taller than the crop's radius
    return frames, top


def test_a_tall_objects_fused_cloud_holds_the_table_under_it(tall_bottle):
    frames, click = tall_bottle
    fused = fuse_views(frames, click)
    points = fused.points_base
    on_table = np.abs(points[:, 2] - TABLE_TOP_Z_M) < SUPPORT_DISTANCE_M
    near = np.linalg.norm(points[:, :2] - click[:2], axis=1) < 0.1
    assert (on_table & near).sum() > 1000, (on_table & near).sum()   # the table round the bottle's foot
    support = fit_support_plane(points, distance_m=SUPPORT_DISTANCE_M, up=UP_BASE, near_point=click)
    assert support is not None and abs(support.height_m(np.array([click[0], click[1], TABLE_TOP_Z_M]))) < 0.003
    # The object is cut from that table whole: from its foot to its cap.
    obj = object_points_near(points, click)
    assert obj[:, 2].min() - TABLE_TOP_Z_M < 0.02 and obj[:, 2].max() > click[2] - 0.01
    # The crop is a column round the click: below, down to crop_below_m; elsewhere, crop_radius_m.
    r = DEFAULT_FUSION.crop_radius_m
    assert np.linalg.norm(points[:, :2] - click[:2], axis=1).max() <= r + 1e-9
    assert -DEFAULT_FUSION.crop_below_m - 1e-9 <= (points[:, 2] - click[2]).min()
    assert (points[:, 2] - click[2]).max() <= r + 1e-9

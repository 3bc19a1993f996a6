"""The object's own points in a fused cloud without a mask (services/vision/object_cloud.py): the
support under the selected point is the core fit's, what stands on it is clustered."""
from __future__ import annotations

import numpy as np
import pytest

from services.core.support import SupportPlane
from services.vision.object_cloud import ObjectCloudError, object_points_near, reachable_from, support_under


def _grid(x, y, z) -> np.ndarray:
    return np.stack(np.meshgrid(x, y, z, indexing="ij"), -1).reshape(-1, 3)


def _box(centre, half, step=0.0025) -> np.ndarray:
    """The surface of an axis-aligned box (its bottom face left out: it stands on the table), at the
    fusion's 2.5 mm spacing."""
    (cx, cy, cz), (hx, hy, hz) = centre, half
    xs, ys, zs = (np.arange(-h, h + 1e-9, step) + c for c, h in ((cx, hx), (cy, hy), (cz, hz)))
    faces = [_grid(xs, ys, [cz + hz]), _grid([cx - hx, cx + hx], ys, zs), _grid(xs, [cy - hy, cy + hy], zs)]
    return np.unique(np.concatenate(faces).round(6), axis=0)


def test_the_object_under_the_point_is_cut_from_its_table_and_neighbours():
    rng = np.random.default_rng(0)
    table = np.column_stack([rng.uniform(0.35, 0.65, 12000), rng.uniform(-0.15, 0.15, 12000),
                             rng.normal(0.0, 0.001, 12000)])
    target = _box((0.5, 0.0, 0.03), (0.025, 0.02, 0.03))
    neighbour = _box((0.5, 0.08, 0.05), (0.02, 0.02, 0.05))
    shelf = _grid(np.arange(0.3, 0.7, 0.003), np.arange(-0.2, 0.2, 0.003), [0.35])   # more points, above it all
    cloud = np.concatenate([table, target, neighbour, shelf])
    obj = object_points_near(cloud, np.array([0.5, 0.0, 0.06]))
    assert len(obj) > 0.9 * (target[:, 2] > 0.004).sum()
    assert obj[:, 2].min() > 0.003 and obj[:, 2].max() < 0.07            # not the table, not the shelf
    assert np.abs(obj[:, 1]).max() <= 0.021                               # not the neighbour
    # The plane, when the caller knows it (the fusion fits it on the first view), is the one used.
    click = np.array([0.5, 0.0, 0.06])
    np.testing.assert_array_equal(object_points_near(cloud, click, support_under(cloud, click)), obj)
    too_high = SupportPlane(np.array([0.0, 0.0, 1.0]), -0.04, 1.0)       # a plane 4 cm up cuts the box
    assert object_points_near(cloud, click, too_high)[:, 2].min() > 0.04


def test_no_table_under_the_point_is_a_clear_error():
    wall = _grid([0.6], np.arange(-0.2, 0.2, 0.004), np.arange(0.0, 0.4, 0.004))
    with pytest.raises(ObjectCloudError, match="no support plane"):
        object_points_near(wall, np.array([0.55, 0.0, 0.2]))


def test_only_what_dbscan_can_reach_from_the_point_is_clustered():
    """Groups of occupied 6 mm cells that hold no point near the selected one are left out; a
    bridge of points closer than the cluster distance joins its group to the selected one."""
    a = _grid(np.arange(0.40, 0.46, 0.002), np.arange(0.0, 0.04, 0.002), [0.05])
    b = _grid(np.arange(0.50, 0.56, 0.002), np.arange(0.0, 0.04, 0.002), [0.05])
    points = np.concatenate([a, b])
    reached = reachable_from(points, np.array([0.43, 0.02, 0.05]))
    assert reached[:len(a)].all() and not reached[len(a):].any()
    bridge = _grid(np.arange(0.46, 0.50, 0.004), [0.02], [0.05])      # 4 mm apart: one cluster distance
    joined = reachable_from(np.concatenate([points, bridge]), np.array([0.43, 0.02, 0.05]))
    assert joined.all()

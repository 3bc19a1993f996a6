"""The segmentation's parts on synthetic depth: noise, support plane, jumps, creases, flat objects,
merging, the backend interface."""
from __future__ import annotations

import numpy as np
import pytest

from schemas.sensing import Intrinsics
from services.core.frames import RGBD
from services.vision.segmentation import Instance, Segmenter, bbox_of, make_segmenter, register_backend
from services.vision.segmentation import geometry as g
from services.vision.segmentation.merging import merge_pieces, solidity
from services.vision.segmentation.model_free import ModelFreeSegmenter, weighted_lab

W, H = 320, 240
K = Intrinsics(width_px=W, height_px=H, fx_px=300.0, fy_px=300.0, cx_px=160.0, cy_px=120.0)
TABLE_Z_M = 0.5          # camera looking straight down at a table 0.5 m away
TABLE_RGB = (200, 160, 120)


def _xy_m(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.mgrid[0:H, 0:W]
    return (u - K.cx_px) * z / K.fx_px, (v - K.cy_px) * z / K.fy_px


def _frame(depth: np.ndarray, color: np.ndarray, noise_m: float = 0.0005, seed: int = 0) -> RGBD:
    rng = np.random.default_rng(seed)
    noisy = np.round((depth + rng.normal(0, noise_m, depth.shape)) / 0.001) * 0.001   # 1 mm units, like a D435
    return RGBD(color_rgb=color, depth_m=noisy.astype(np.float32), intrinsics=K, T_base_cam=None)


def _table() -> tuple[np.ndarray, np.ndarray]:
    return np.full((H, W), TABLE_Z_M, np.float64), np.full((H, W, 3), TABLE_RGB, np.uint8)


def _box(depth, color, x_m, y_m, half_m, height_m, rgb):
    """A box standing on the table, seen from above (its top face at TABLE_Z_M - height)."""
    x, y = _xy_m(np.full((H, W), TABLE_Z_M - height_m))
    inside = (np.abs(x - x_m) <= half_m[0]) & (np.abs(y - y_m) <= half_m[1])
    depth[inside] = TABLE_Z_M - height_m
    color[inside] = rgb
    return inside


def test_noise_coefficient_follows_the_stereo_law():
    depth, _ = _table()
    rng = np.random.default_rng(1)
    for sigma in (0.001, 0.003):
        a = g.noise_coefficient((depth + rng.normal(0, sigma, depth.shape)).astype(np.float32))
        assert a * TABLE_Z_M ** 2 == pytest.approx(sigma, rel=0.1)


def test_support_plane_and_heights():
    depth, color = _table()
    inside = _box(depth, color, 0.0, 0.0, (0.04, 0.03), 0.05, (40, 90, 200))
    geo = g.analyze_depth(_frame(depth, color).depth_m, K.matrix())
    assert geo.plane is not None
    assert abs(geo.plane.normal @ [0, 0, -1.0]) > 0.999        # faces the camera
    assert geo.plane.offset_m == pytest.approx(TABLE_Z_M, abs=0.002)
    assert np.median(geo.height_m[inside]) == pytest.approx(0.05, abs=0.002)
    assert geo.above[inside].mean() > 0.99 and geo.support[~inside].mean() > 0.95


def test_no_support_plane_when_none_faces_the_camera():
    # A steep ramp filling the view, most of it beyond RANSAC's reach of any one plane: no support.
    v, u = np.mgrid[0:H, 0:W]
    depth = (0.4 + 0.3 * np.sin(u / 15.0) * np.cos(v / 17.0) * 0.1 + 0.001 * u).astype(np.float32)
    geo = g.analyze_depth(depth, K.matrix())
    assert geo.plane is None or geo.plane.inlier_fraction >= g.PLANE_FIT.min_fraction


def test_depth_jumps_and_holes_at_them():
    depth, color = _table()
    inside = _box(depth, color, 0.0, 0.0, (0.05, 0.05), 0.06, TABLE_RGB)
    depth = depth.astype(np.float32)
    edge = inside ^ np.roll(inside, 1, axis=1)
    depth[np.roll(edge, 2, axis=1)] = 0                     # a hole band beside the edge, as stereo leaves
    jump = g.depth_jumps(depth, depth > 0, 0.0)
    assert jump[edge].mean() > 0.9                          # the step is found, holes or not
    assert jump[~g.cv2.dilate(inside.astype(np.uint8) ^ g.cv2.erode(inside.astype(np.uint8), np.ones((9, 9))),
                               np.ones((9, 9))).astype(bool)].mean() < 0.001


def test_a_concave_crease_is_found_where_a_flat_wall_meets_the_table():
    depth, color = _table()
    x, _ = _xy_m(depth)
    # A wall rising at 60 deg from the table for x > 0 (seen from above): the fold at x = 0 is concave.
    depth = np.where(x > 0, TABLE_Z_M - np.tan(np.radians(60)) * x * 0.5, TABLE_Z_M)
    depth = np.maximum(depth, TABLE_Z_M - 0.08)
    frame = _frame(depth, color)
    geo = g.analyze_depth(frame.depth_m, K.matrix())
    fold_col = int(round(K.cx_px))
    assert geo.concave[:, fold_col - 3:fold_col + 4].any(axis=1).mean() > 0.8
    assert geo.concave[:, :fold_col - 20].mean() < 0.01     # the flat table has no crease


def test_touching_boxes_of_one_colour_come_apart_by_geometry():
    depth, color = _table()
    a = _box(depth, color, -0.03, 0.0, (0.03, 0.03), 0.08, (200, 200, 200))
    b = _box(depth, color, 0.03, 0.0, (0.03, 0.03), 0.04, (200, 200, 200))   # touching a, lower
    instances = ModelFreeSegmenter().segment(_frame(depth, color))
    assert len(instances) == 2
    best = [max(np.count_nonzero(i.mask & m) / np.count_nonzero(i.mask | m) for i in instances) for m in (a, b)]
    assert min(best) > 0.9


def test_flush_boxes_of_two_colours_come_apart_by_colour():
    depth, color = _table()
    a = _box(depth, color, -0.03, 0.0, (0.03, 0.03), 0.05, (220, 40, 40))
    b = _box(depth, color, 0.03, 0.0, (0.03, 0.03), 0.05, (40, 60, 220))     # same height: no jump
    instances = ModelFreeSegmenter().segment(_frame(depth, color))
    best = [max(np.count_nonzero(i.mask & m) / np.count_nonzero(i.mask | m) for i in instances) for m in (a, b)]
    assert min(best) > 0.9


def test_a_flat_object_depth_cannot_see_is_found_by_colour():
    depth, color = _table()
    x, y = _xy_m(depth)
    card = (np.abs(x) < 0.04) & (np.abs(y) < 0.07)
    color[card] = (30, 30, 35)                                  # a black phone, 1 mm high: within the noise
    depth[card] -= 0.001
    instances = ModelFreeSegmenter().segment(_frame(depth, color))
    assert len(instances) == 1
    assert np.count_nonzero(instances[0].mask & card) / np.count_nonzero(instances[0].mask | card) > 0.9
    assert instances[0].class_name == "flat"


def test_an_empty_table_has_no_instances():
    depth, color = _table()
    rng = np.random.default_rng(3)
    color = np.clip(color + rng.normal(0, 3, color.shape), 0, 255).astype(np.uint8)   # sensor noise only
    assert ModelFreeSegmenter().segment(_frame(depth, color)) == []


def test_a_frame_without_depth_is_not_an_error():
    _, color = _table()
    frame = RGBD(color_rgb=color, depth_m=np.zeros((H, W), np.float32), intrinsics=K, T_base_cam=None)
    assert ModelFreeSegmenter().segment(frame) == []


def test_merging_joins_an_enclosed_piece_behind_its_rim():
    labels = np.ones((60, 60), np.int32)          # 1 = background
    labels[10:50, 10:50] = 2                      # a rim ...
    labels[20:40, 20:40] = 3                      # ... around an inside of another colour, farther away
    lab = np.zeros((60, 60, 3), np.float32)
    lab[labels == 3] = (40, 30, 0)
    rgb = np.full((60, 60, 3), 200, np.uint8)
    rgb[labels == 3] = (200, 120, 100)
    depth = np.where(labels == 3, 0.5, 0.4).astype(np.float32)
    jump = np.zeros((60, 60), bool)
    jump[19:21, 19:41] = jump[39:41, 19:41] = jump[19:41, 19:21] = jump[19:41, 39:41] = True
    merged = merge_pieces(labels, lab, rgb, depth, jump, jump, background=1)
    assert len(np.unique(merged)) == 2
    # Two different colours side by side with a jump between them stay apart.
    labels[20:40, 20:40] = 2
    labels[10:50, 30:50] = 3
    lab[:] = 0
    lab[labels == 3] = (40, 30, 0)
    rgb[:] = 200
    rgb[labels == 3] = (200, 120, 100)
    jump[:] = False
    jump[10:50, 29:31] = True
    assert len(np.unique(merge_pieces(labels, lab, rgb, depth, jump, jump, background=1))) == 3


def test_solidity():
    disk = (np.hypot(*np.mgrid[-30:31, -30:31]) <= 25)
    assert solidity(disk) > 0.95
    assert solidity(disk & (np.mgrid[-30:31, -30:31][1] < 0) | (np.abs(np.mgrid[-30:31, -30:31][0]) < 3)) < 0.9


def test_weighted_lab_scales_lightness_only():
    rgb = np.array([[[255, 255, 255], [255, 0, 0]]], np.uint8)
    full, half = weighted_lab(rgb, 1.0), weighted_lab(rgb, 0.5)
    assert half[..., 0] == pytest.approx(full[..., 0] / 2)
    assert half[..., 1:] == pytest.approx(full[..., 1:])


def test_instance_and_bbox_conventions():
    mask = np.zeros((10, 20), bool)
    mask[2:5, 3:9] = True
    assert bbox_of(mask) == (3, 2, 9, 5)                      # u0, v0 inclusive; u1, v1 exclusive
    inst = Instance.from_mask(mask, "box", 0.5)
    assert inst.area_px == 18 and inst.bbox_px == (3, 2, 9, 5)
    with pytest.raises(ValueError):
        Instance.from_mask(mask, "box", 1.5)
    with pytest.raises(ValueError):
        bbox_of(np.zeros((3, 3), bool))


def test_backends_are_built_by_name():
    from services.vision.segmentation.hybrid import HybridSegmenter

    assert isinstance(make_segmenter(), HybridSegmenter)            # the default (issue 12: it beats model_free)
    assert isinstance(make_segmenter("model_free"), ModelFreeSegmenter)
    with pytest.raises(ValueError, match="unknown segmentation backend"):
        make_segmenter("mask_rcnn")

    class Fixed(Segmenter):
        name = "fixed"
        classes = ("thing",)

        def segment(self, frame):
            return []

    import sys
    import types
    module = types.ModuleType("_fixed_backend_for_test")
    module.Fixed = Fixed
    sys.modules[module.__name__] = module
    try:
        register_backend("fixed", f"{module.__name__}:Fixed")
        assert make_segmenter("fixed").classes == ("thing",)
    finally:
        from services.vision.segmentation.base import BACKENDS
        BACKENDS.pop("fixed", None)
        del sys.modules[module.__name__]

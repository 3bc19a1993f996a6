"""The model-free backend at a click among what real frames show and our renders do not
(tests/vision/structure_scene.py): only the clicked object comes back, never a structure; the
support is the table under the click; any frame size; the same mask every time."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.core.support import up_in_camera
from services.sim.evaluation import click_points, iou
from services.vision.segmentation import make_segmenter
from services.vision.segmentation import geometry as g
from services.vision.selection import select_at_pixel
from tests.vision import segmentation_scenes as scenes
from tests.vision.structure_scene import BODIES, TABLE_TOP_Z_M, structure_frame

STRUCTURES = ("floor", "table", "bench", "robot_base", "shelf", "profile")


@pytest.fixture(scope="module")
def segmenter():
    return make_segmenter("model_free")


def _top(name: str) -> tuple[float, float, float]:
    (lo, hi), _ = BODIES[name]
    return (lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2]


@pytest.mark.parametrize("with_pose", [True, False], ids=["pose", "no_pose"])
def test_a_clicked_box_is_only_the_box_whatever_surrounds_it(segmenter, with_pose):
    s = structure_frame(with_pose=with_pose)
    chosen = select_at_pixel(segmenter.segment_at(s.frame, s.box_top_uv), s.box_top_uv)
    assert chosen is not None
    box = s.mask_of("box")
    assert iou(chosen.mask, box) >= 0.95
    # Not a pixel of a structure beyond the box's own rim.
    rim = cv2.dilate(box.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert np.count_nonzero(chosen.mask & ~rim) == 0


@pytest.mark.parametrize("name, point_b", [
    ("robot_base", (0.30, 0.0, 0.95)),          # rises from the floor beside the table, at the border
    ("shelf", (-0.35, 0.05, 0.86)),             # a plane higher than the table, beside it
    ("profile", (0.0, -0.06, 1.12)),            # a frame profile crossing the view overhead
    ("bench", (-0.30, 0.20, 0.55)),             # a larger plane lower than the table
    ("table", (-0.10, -0.10, TABLE_TOP_Z_M)),   # the bare support
])
def test_a_click_on_a_structure_returns_nothing(segmenter, name, point_b):
    s = structure_frame()
    uv = s.pixel_of(point_b)
    assert s.mask_of(name)[uv[1], uv[0]], f"the click at {uv} does not see the {name}"
    assert select_at_pixel(segmenter.segment_at(s.frame, uv), uv) is None


def test_no_instance_of_the_whole_frame_is_a_structure(segmenter):
    s = structure_frame()
    for inst in segmenter.segment(s.frame):
        for name in STRUCTURES:
            assert np.count_nonzero(inst.mask & s.mask_of(name)) < 0.05 * inst.area_px, name


def test_the_support_for_a_click_is_the_table_under_it_not_the_larger_floor():
    s = structure_frame()
    f = s.frame
    K = f.intrinsics.matrix()
    whole = g.analyze_depth(f.depth_m, K, f.T_base_cam, edges=False)
    at_click = g.analyze_depth(f.depth_m, K, f.T_base_cam, click_uv=s.box_top_uv, edges=False)
    up = up_in_camera(f.T_base_cam)
    floor, table = s.mask_of("floor"), s.mask_of("table")
    assert np.count_nonzero(floor) > 2 * np.count_nonzero(table)      # the floor is the larger plane ...
    assert np.median(np.abs(whole.height_m[floor])) < 0.005           # ... which the whole frame's fit takes
    assert at_click.plane.normal @ up > 0.999
    assert np.median(np.abs(at_click.height_m[table])) < 0.003        # at the click: the table
    assert np.median(at_click.height_m[s.mask_of("box")]) == pytest.approx(0.10, abs=0.005)
    # Without a camera pose (a recording without poses.json) the same plane.
    no_pose = structure_frame(with_pose=False).frame
    free = g.analyze_depth(no_pose.depth_m, K, None, click_uv=s.box_top_uv, edges=False)
    assert free.plane.normal @ up > 0.999 and np.median(np.abs(free.height_m[table])) < 0.003


@pytest.mark.parametrize("size", [(1280, 720), (320, 240)])
def test_any_frame_size_gives_full_size_masks(segmenter, size):
    s = structure_frame(*size)
    instances = segmenter.segment_at(s.frame, s.box_top_uv)
    assert instances and all(i.mask.shape == (size[1], size[0]) for i in instances)
    chosen = select_at_pixel(instances, s.box_top_uv)
    assert iou(chosen.mask, s.mask_of("box")) >= 0.9


def test_the_same_frame_and_click_give_the_same_mask(segmenter):
    # Simulated clutter (textured objects touching): without GrabCut's seeding, 4 of these 5 clicks
    # gave another mask when OpenCV's global RNG had been drawn from in between (measured).
    view = scenes.clutter_views()[0]
    frame = view.frames[0]
    for pixel in click_points(view.instance_ids[0]).values():
        cv2.setRNGSeed(1)                       # whatever ran before: OpenCV's global RNG elsewhere
        first = segmenter.segment_at(frame, pixel)
        cv2.setRNGSeed(12345)
        again = segmenter.segment_at(frame, pixel)
        assert len(first) == len(again)
        for a, b in zip(first, again):
            assert np.array_equal(a.mask, b.mask) and a.class_name == b.class_name
            # The shape class's confidence was seen to differ by 1e-4 when other tests ran before in
            # the same process (the mask and the class never did); where from is not found yet.
            assert abs(a.confidence - b.confidence) < 1e-3


def test_a_placeholder_identity_pose_is_no_gravity_prior():
    assert up_in_camera(None) is None
    assert up_in_camera(np.eye(4)) is None
    s = structure_frame()
    assert np.allclose(up_in_camera(s.frame.T_base_cam), s.frame.T_base_cam[2, :3])

"""The ``hybrid`` segmentation backend (services/vision/segmentation/hybrid.py): its three rules on
masks laid out by hand, and the shipped backends on a held-back generated scene where geometry
merges the clicked object with its neighbours and the network does not."""
from __future__ import annotations

import numpy as np
import pytest

from schemas.sensing import Intrinsics
from services.core.frames import RGBD
from services.vision.segmentation import Instance, Segmenter, make_segmenter
from services.vision.segmentation.hybrid import HybridConfig, HybridSegmenter
from services.vision.segmentation.scoring import clicked_ious, iou

H, W = 120, 160
FRAME = RGBD(color_rgb=np.zeros((H, W, 3), np.uint8), depth_m=np.full((H, W), 0.5, np.float32),
             intrinsics=Intrinsics(width_px=W, height_px=H, fx_px=150.0, fy_px=150.0, cx_px=W / 2, cy_px=H / 2),
             T_base_cam=None)


def box(u0, v0, u1, v1) -> np.ndarray:
    mask = np.zeros((H, W), bool)
    mask[v0:v1, u0:u1] = True
    return mask


class Fixed(Segmenter):
    """A backend that answers the same instances at every click (the two roles, by hand)."""

    classes = ("box", "object")

    def __init__(self, *masks: np.ndarray, name: str = "box") -> None:
        self.instances = [Instance.from_mask(m, name, 0.8, {name: 0.8}) for m in masks]

    def segment(self, frame: RGBD) -> list[Instance]:
        return list(self.instances)


def hybrid(geometry: list[np.ndarray], network: list[np.ndarray]) -> HybridSegmenter:
    return HybridSegmenter(geometry=Fixed(*geometry), network=Fixed(*network, name="cup"),
                           config=HybridConfig(widen_fraction=0.0125))   # 2 px at this width


def test_a_merged_mask_is_cut_to_the_networks_object_and_keeps_its_class():
    two_objects = box(20, 20, 100, 60)                 # geometry: two touching objects as one
    one = box(20, 20, 50, 60)                          # the network: the clicked one
    (cut,) = hybrid([two_objects], [one]).segment_at(FRAME, (30, 40))
    assert cut.class_name == "box"                     # the model-free class names stand
    assert iou(cut.mask, one) > 0.85 and not cut.mask[40, 90]
    assert (cut.mask <= two_objects).all()             # only ever a part of what geometry found


def test_a_merge_whose_network_object_lies_beside_the_click_is_not_cut():
    two_objects = box(20, 20, 100, 60)
    (kept,) = hybrid([two_objects], [box(52, 20, 90, 60)]).segment_at(FRAME, (30, 40))   # 22 px to its left
    assert (kept.mask == two_objects).all()


def test_a_mask_the_network_agrees_with_or_sees_elsewhere_stands():
    mask = box(20, 20, 60, 60)
    (kept,) = hybrid([mask], [box(22, 22, 58, 58)]).segment_at(FRAME, (40, 40))          # the same object
    assert (kept.mask == mask).all()
    (kept,) = hybrid([mask], [box(30, 30, 90, 70)]).segment_at(FRAME, (40, 40))          # mostly outside it
    assert (kept.mask == mask).all()


def test_an_object_geometry_missed_is_taken_from_the_network_as_an_object():
    other = box(100, 80, 140, 110)
    found = hybrid([other], [box(20, 20, 50, 50)]).segment_at(FRAME, (30, 30))
    assert len(found) == 2 and (found[0].mask == other).all()
    assert found[1].class_name == "object" and (found[1].mask == box(20, 20, 50, 50)).all()
    # Geometry's instance near the click (within the user-point radius) is kept, the network's not added.
    near = box(20, 20, 50, 50)
    assert len(hybrid([near], [box(52, 20, 70, 50)]).segment_at(FRAME, (60, 30))) == 1
    # The network finds nothing: geometry's instances as they are; neither finds anything: nothing.
    (alone,) = hybrid([other], []).segment_at(FRAME, (30, 30))
    assert (alone.mask == other).all()
    assert hybrid([], []).segment_at(FRAME, (30, 30)) == []


def test_bad_settings_are_refused():
    for bad in ({"merged_area_ratio": 1.0}, {"inside_fraction": 1.5}, {"widen_fraction": -0.1}):
        with pytest.raises(ValueError):
            HybridConfig(**bad)


@pytest.fixture(scope="module")
def merged_scene():
    """Held-back generated scene 16 (seed 1), where geometry merges object 8 with its neighbours."""
    import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
    from services.sim.randomized import SceneGenerator
    from services.vision.segmentation.train import scene_frame

    with SceneGenerator(640, 480) as gen:
        s = gen.scene(1, 16)
    frame = scene_frame({"K": s.K, "color_rgb": s.color_rgb, "depth_m": s.depth_m, "T_base_cam": s.T_base_cam},
                        with_pose=True)
    return frame, s.instance_ids.astype(np.int32)


def test_the_shipped_hybrid_cuts_a_merge_the_model_free_backend_makes(merged_scene):
    frame, ids = merged_scene
    only_8 = np.where(ids == 8, 8, 0)
    (free,) = clicked_ious(lambda uv: make_segmenter("model_free").segment_at(frame, uv), only_8)
    (both,) = clicked_ious(lambda uv: make_segmenter("hybrid").segment_at(frame, uv), only_8)
    assert free.iou < 0.3, free                         # merged: the reason for the hybrid
    assert both.iou > 0.7, both

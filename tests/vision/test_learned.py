"""The learned click-prompted segmenter: the shipped weights, the crop geometry, any frame size, bad
weights files, and one training run on a tiny generated set."""
from __future__ import annotations

import argparse
import json

import cv2
import numpy as np
import pytest
import torch

from schemas.sensing import Intrinsics
from services.core.frames import RGBD
from services.vision.segmentation import BACKENDS, WeightsError, make_segmenter
from services.vision.segmentation.click_crop import CropParams, crop_window, cut_crop, paste_back
from services.vision.segmentation.learned import DEFAULT_WEIGHTS, LearnedConfig, LearnedSegmenter, save_weights
from services.vision.segmentation.network import ClickSegNet, NetworkShape
from services.vision.segmentation.scoring import clicked_ious, iou
from tests.vision.learned_scenes import write_scenes
from tests.vision.segmentation_scenes import clutter_views

#: Mean IoU of clicked objects on the simulated clutter views that the shipped weights must reach
#: (measured 0.81 over the 4 views, 0.92 on the top-down one at 320x240, 640x480 and 1280x720; an
#: untrained network scores under 0.1).
MIN_MEAN_IOU = 0.7
MIN_TOP_DOWN_IOU = 0.8


@pytest.fixture(scope="module")
def segmenter() -> LearnedSegmenter:
    return LearnedSegmenter()


def _resized(frame: RGBD, ids: np.ndarray, width: int, height: int) -> tuple[RGBD, np.ndarray]:
    """The frame as a camera of another resolution (same field of view) would see it."""
    h, w = frame.shape
    sx, sy = width / w, height / h
    k = frame.intrinsics
    shrink = sx < 1
    color = cv2.resize(frame.color_rgb, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    depth = cv2.resize(frame.depth_m, (width, height), interpolation=cv2.INTER_NEAREST)
    labels = cv2.resize(ids.astype(np.int32).astype(np.float32), (width, height), interpolation=cv2.INTER_NEAREST)
    intr = Intrinsics(width_px=width, height_px=height, fx_px=k.fx_px * sx, fy_px=k.fy_px * sy,
                      cx_px=(k.cx_px + 0.5) * sx - 0.5, cy_px=(k.cy_px + 0.5) * sy - 0.5)
    return RGBD(color_rgb=color, depth_m=depth, intrinsics=intr, T_base_cam=None), labels.astype(np.int32)


def test_registered_and_the_shipped_weights_load(segmenter):
    assert BACKENDS["learned"].endswith(":LearnedSegmenter")
    assert DEFAULT_WEIGHTS.is_file() and DEFAULT_WEIGHTS.stat().st_size < 20e6
    card = json.loads(DEFAULT_WEIGHTS.with_suffix(".json").read_text())
    assert tuple(card["classes"]) == segmenter.classes
    assert {"can", "box", "bowl", "sports ball"} <= set(segmenter.classes)
    assert {"mean_iou", "class_accuracy"} <= set(card["heldback"])
    assert isinstance(make_segmenter("learned"), LearnedSegmenter)


def test_clicked_objects_in_simulated_clutter(segmenter):
    """Objects touching each other, seen from two angles: the clicked one's mask, not its neighbours'."""
    ious = []
    for view in clutter_views():
        frame = RGBD(color_rgb=view.frames[0].color_rgb, depth_m=view.frames[0].depth_m,
                     intrinsics=view.frames[0].intrinsics, T_base_cam=None)     # works without a camera pose
        ious += [r.iou for r in clicked_ious(lambda uv: segmenter.segment_at(frame, uv), view.instance_ids[0])]
    assert len(ious) >= 15
    assert np.mean(ious) >= MIN_MEAN_IOU, sorted(np.round(ious, 2))


def test_a_click_on_the_table_finds_nothing(segmenter):
    view = clutter_views()[0]
    frame, ids = view.frames[0], view.instance_ids[0]
    # Table pixels far from every object (at least 60 px away).
    far = cv2.distanceTransform((ids == 0).astype(np.uint8), cv2.DIST_L2, 5) > 60
    far &= frame.depth_m > 0
    rows, cols = np.nonzero(far)
    picks = np.random.default_rng(0).choice(len(rows), 8, replace=False)
    found = [segmenter.segment_at(frame, (int(cols[i]), int(rows[i]))) for i in picks]
    assert sum(bool(f) for f in found) <= 1
    assert all(inst.confidence < 0.9 for f in found for inst in f)


@pytest.mark.parametrize("size", [(1280, 720), (320, 240)])
def test_any_frame_size(segmenter, size):
    """The top-down clutter view as cameras of other resolutions see it: the same masks, at the frame's size."""
    view = clutter_views()[0]
    frame, ids = _resized(view.frames[0], view.instance_ids[0], *size)
    min_px = int(1500 * size[0] * size[1] / 640 / 480)
    results = clicked_ious(lambda uv: segmenter.segment_at(frame, uv), ids, min_px=min_px)
    assert len(results) == 5
    assert np.mean([r.iou for r in results]) >= MIN_TOP_DOWN_IOU, [round(r.iou, 2) for r in results]
    found = segmenter.segment_at(frame, results[0].pixel_uv)
    assert found and found[0].mask.shape == (size[1], size[0])


def test_segment_without_a_click_gives_objects_that_do_not_overlap(segmenter):
    view = clutter_views()[0]
    instances = segmenter.segment(view.frames[0])
    assert len(instances) >= 3
    total = np.sum([i.mask for i in instances], axis=0)
    assert total.max() == 1
    # Most instances are one of the objects.
    ids = view.instance_ids[0]
    best = [max(iou(i.mask, ids == k) for k in range(1, ids.max() + 1)) for i in instances]
    assert np.median(best) > 0.6, best


def test_crop_round_trip_at_every_scale():
    """A mask cut into a crop and pasted back lands on the same pixels, at any resolution and distance
    (an 8 x 6 cm object, in crops as wide as the backend's widest retry)."""
    size = CropParams().size_px
    for h, w, fx, depth, width in [(480, 640, 615, 0.4, 0.32), (720, 1280, 900, 0.3, 0.82), (240, 320, 300, 0.8, 0.32),
                                   (480, 640, 615, 1.2, 0.51)]:
        mask = np.zeros((h, w), bool)
        du, dv = int(fx * 0.08 / depth), int(fx * 0.06 / depth)
        mask[h // 2 - dv // 2:h // 2 + dv // 2, w // 2 - du // 3:w // 2 + 2 * du // 3] = True
        win = crop_window((h, w), fx, fx, (w / 2 + 5, h / 2 - 3), depth, width)
        _, d, cut = cut_crop(np.zeros((h, w, 3), np.uint8), np.full((h, w), depth, np.float32), win, size, mask)
        assert iou(paste_back(cut, win) > 0.5, mask) > 0.93
        # Beyond the image the crop has no depth; inside, the depth is the frame's.
        assert np.allclose(d[d > 0], depth, atol=1e-4)


def test_missing_corrupt_or_mismatched_weights(tmp_path):
    with pytest.raises(WeightsError, match="no weights file"):
        LearnedSegmenter(LearnedConfig(weights=tmp_path / "none.pt"))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file at all")
    with pytest.raises(WeightsError, match="not a readable weights file"):
        LearnedSegmenter(weights=bad)
    other = tmp_path / "other.pt"
    net = ClickSegNet(NetworkShape(widths=(8, 16, 32, 48, 64), n_classes=3))
    save_weights(other, net, ["a", "b", "c"], CropParams())
    blob = torch.load(other, weights_only=True)
    blob["shape"]["widths"] = [12, 24, 48, 96, 128]          # claims another architecture than it holds
    torch.save(blob, other)
    with pytest.raises(WeightsError, match="does not match"):
        LearnedSegmenter(weights=other)


def test_cli_default_graspable_is_the_backends_classes():
    from services.vision.__main__ import _segmenter, _UsageError

    segmenter, graspable = _segmenter(argparse.Namespace(graspable=None, backend="learned"))
    assert graspable == list(segmenter.classes)
    with pytest.raises(_UsageError, match="not among the learned backend's classes"):
        _segmenter(argparse.Namespace(graspable="cylinder", backend="learned"))


def test_training_on_a_tiny_set_writes_loadable_weights(tmp_path):
    from services.vision.segmentation.train import TrainParams, train

    data = write_scenes(tmp_path / "data", 2, seed=7)
    out = tmp_path / "w.pt"
    params = TrainParams(batch_size=4, shuffle_buffer=8)
    card = train([data], out, heldback=data, epochs=3, params=params, log=lambda _s: None, threads=1)
    assert card["steps"] >= 3 and out.is_file()
    assert json.loads(out.with_suffix(".json").read_text())["heldback"]["clicks"] >= 1
    seg = LearnedSegmenter(weights=out)
    assert seg.classes == tuple(card["classes"])


def test_a_few_steps_on_one_batch_lower_the_loss():
    from services.vision.segmentation.train import TrainParams, losses

    torch.manual_seed(0)
    x = torch.randn(4, 9, 96, 96)
    y = torch.zeros(4, 96, 96)
    y[:, 30:60, 35:70] = 1.0
    c = torch.tensor([0, 1, 2, -1])
    net = ClickSegNet(NetworkShape(n_classes=3))
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3)
    first = None
    for _ in range(8):
        loss, _parts = losses(net(x), y, c, c >= 0, TrainParams())
        first = float(loss.detach()) if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss.detach()) < 0.8 * first


def test_vision_config_builds_the_learned_backend(tmp_path):
    from services.vision.wiring import VisionConfig

    config = VisionConfig(segmenter="learned")
    assert config.graspable is None                 # the service takes the backend's classes
    assert isinstance(config.make_segmenter(), LearnedSegmenter)
    with pytest.raises(WeightsError, match="no weights file"):
        VisionConfig(segmenter="learned", learned_weights=tmp_path / "none.pt").make_segmenter()


def test_a_click_without_depth_nearby_finds_nothing_and_a_click_off_the_image_is_an_error(segmenter):
    frame = clutter_views()[0].frames[0]
    holes = RGBD(color_rgb=frame.color_rgb, depth_m=np.zeros_like(frame.depth_m), intrinsics=frame.intrinsics,
                 T_base_cam=None)
    assert segmenter.segment_at(holes, (320, 240)) == []
    with pytest.raises(ValueError, match="outside"):
        segmenter.segment_at(frame, (640, 10))

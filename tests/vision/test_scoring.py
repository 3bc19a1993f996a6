"""The scoring helpers: interior clicks that never fall on an edge, IoU, label images read and written."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.vision.segmentation.base import Instance
from services.vision.segmentation.scoring import (LabelsError, clicked_ious, click_points, interior_point, iou,
                                                  read_labels, write_labels)


def test_the_interior_point_is_the_pixel_farthest_from_the_boundary():
    # A U shape: its centroid lies in the gap, off the object; the click lands inside the thick base.
    mask = np.zeros((100, 100), bool)
    mask[20:80, 10:30] = mask[20:80, 70:90] = True                   # the arms, 20 px wide
    mask[60:95, 10:90] = True                                        # the base, 35 px thick
    u, v = interior_point(mask)
    dist = cv2.distanceTransform(np.pad(mask, 1).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_5)[1:-1, 1:-1]
    assert mask[v, u] and dist[v, u] == dist.max() >= 17
    assert 60 + 15 <= v <= 95 - 15                                   # well inside the base
    with pytest.raises(ValueError, match="empty mask"):
        interior_point(np.zeros((5, 5), bool))


def test_an_object_cut_by_the_image_edge_is_clicked_inside_what_is_visible():
    mask = np.zeros((60, 100), bool)
    mask[10:50, :30] = True                                          # runs off the left edge
    u, v = interior_point(mask)
    assert 13 <= u <= 16 and 20 <= v <= 40       # halfway across, not on column 0 (unpadded, it would be)


def test_click_points_skip_slivers_and_background():
    ids = np.zeros((80, 80), np.int32)
    ids[5:45, 5:45] = 1                                              # 1600 px
    ids[60:70, 60:70] = 2                                            # 100 px: a sliver
    ids[0, :] = -1                                                   # the sim's robot: not an instance
    assert set(click_points(ids)) == {1}
    assert set(click_points(ids, min_px=50)) == {1, 2}


def test_iou_and_clicked_ious():
    a = np.zeros((10, 10), bool)
    a[:, :5] = True
    b = np.zeros((10, 10), bool)
    b[:, 2:7] = True
    assert iou(a, b) == pytest.approx(30 / 70) and iou(a, a) == 1.0 and iou(~a & a, ~a & a) == 0.0
    ids = np.zeros((100, 100), np.int32)
    ids[5:45, 5:45] = 1
    ids[85:95, 85:95] = 2                                            # beyond the 25 px user-point radius
    seen = ids == 1
    seen[5:10] = False                                               # the backend misses a strip
    results = clicked_ious([Instance.from_mask(seen, "box", 0.8)], ids, min_px=50)
    assert [(r.object_id, r.class_name, r.confidence) for r in results] == [(1, "box", 0.8), (2, "", 0.0)]
    assert results[0].iou == pytest.approx(35 / 40) and results[1].iou == 0.0
    # Within the radius, the click on 2 selects the box next to it: its IoU with 2 is 0 all the same.
    near = clicked_ious([Instance.from_mask(seen, "box", 0.8)], ids, radius_px=100, min_px=50)
    assert [(r.object_id, r.class_name, r.iou) for r in near][1] == (2, "box", 0.0)


def test_labels_read_as_ids_and_as_colours(tmp_path):
    ids = np.zeros((30, 40), np.int32)
    ids[2:10, 2:10], ids[15:25, 5:30], ids[0, 0] = 3, 700, -1
    path = write_labels(tmp_path / "sub" / "ids.png", ids)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw[0, 0] == 0                 # below 0 (the robot) is background
    got = read_labels(path, (30, 40))
    assert got.colors_rgb == {} and got.areas_px() == {3: 64, 700: 250}
    eight = tmp_path / "eight.png"
    cv2.imwrite(str(eight), np.clip(ids, 0, 255).astype(np.uint8))
    assert read_labels(eight).areas_px() == {3: 64, 255: 250}

    rgb = np.zeros((30, 40, 3), np.uint8)
    rgb[2:10, 2:10] = (255, 0, 0)
    rgb[15:25, 5:30] = (0, 0, 9)
    colour = tmp_path / "colour.png"
    cv2.imwrite(str(colour), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    got = read_labels(colour, (30, 40))
    assert got.colors_rgb == {1: (0, 0, 9), 2: (255, 0, 0)} and got.areas_px() == {1: 250, 2: 64}
    rgba = tmp_path / "rgba.png"
    cv2.imwrite(str(rgba), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGRA))
    assert np.array_equal(read_labels(rgba).ids, got.ids)
    no_black = tmp_path / "no_black.png"                             # every pixel some colour: all instances
    cv2.imwrite(str(no_black), np.full((4, 4, 3), 7, np.uint8))
    assert read_labels(no_black).areas_px() == {1: 16}


def test_bad_label_images_name_the_problem(tmp_path):
    with pytest.raises(LabelsError, match="missing"):
        read_labels(tmp_path / "none.png")
    (tmp_path / "text.png").write_text("hello")
    with pytest.raises(LabelsError, match="not a readable PNG"):
        read_labels(tmp_path / "text.png")
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((3, 4), np.uint8))
    with pytest.raises(LabelsError, match="4x3 pixels, but the frame is 40x30"):
        read_labels(tmp_path / "small.png", (30, 40))
    with pytest.raises(ValueError, match="exceeds what a 16-bit PNG holds"):
        write_labels(tmp_path / "big.png", np.full((2, 2), 70000))

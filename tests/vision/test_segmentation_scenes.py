"""The model-free segmenter on simulated frames: a clicked mug, touching clutter, touching objects of
one colour, phones lying flat (one too thin for depth), a toothbrush's narrow raised handle."""
from __future__ import annotations

import numpy as np
import pytest

from services.vision.segmentation import Instance
from services.sim.evaluation import EXPECTED_CLASSES, click_points, clicked_ious, iou
from services.vision.segmentation.geometry import HEIGHT_MIN_M
from services.vision.segmentation.shape_classes import CLASSES
from services.vision.selection import select_at_pixel
from tests.vision import segmentation_scenes as scenes

#: Two objects touch when closer than this (the scene builder stops at 1 mm; contact settles to < 1 mm).
TOUCH_M = 0.002


@pytest.fixture(scope="module")
def clutter():
    views = scenes.clutter_views()
    return [(view, list(scenes.segmented("clutter", i))) for i, view in enumerate(views)]


def test_a_clicked_mug_gets_its_mask_and_a_sensible_name():
    view = scenes.mug_burst()
    instances = list(scenes.segmented("mug"))
    (object_id, pixel), = click_points(view.instance_ids[0]).items()
    chosen = select_at_pixel(instances, pixel)
    assert chosen is not None
    assert iou(chosen.mask, view.instance_ids[0] == object_id) >= 0.85
    assert chosen.class_name in EXPECTED_CLASSES["mug"], chosen.class_scores
    assert 0.0 < chosen.confidence <= 1.0


def test_instances_are_well_formed(clutter):
    for view, instances in clutter:
        assert instances
        h, w = view.frames[0].shape
        cover = np.zeros((h, w), int)
        for inst in instances:
            assert isinstance(inst, Instance) and inst.mask.shape == (h, w) and inst.mask.dtype == bool
            assert inst.class_name in CLASSES and 0.0 <= inst.confidence <= 1.0
            u0, v0, u1, v1 = inst.bbox_px
            assert inst.mask[v0:v1, u0:u1].sum() == inst.area_px > 0          # the box holds the whole mask ...
            assert inst.mask[v0, u0:u1].any() and inst.mask[v1 - 1, u0:u1].any()  # ... tightly
            assert abs(sum(inst.class_scores.values()) - 1.0) < 1e-6
            cover += inst.mask
        assert cover.max() == 1                                                # masks do not overlap
        # The table is background: most of the image is no instance.
        assert (cover == 0).mean() > 0.3


def test_the_scenes_really_touch(clutter):
    for view, _ in clutter:
        assert max(view.gaps_m) < TOUCH_M, dict(zip(view.names, view.gaps_m))


def test_touching_objects_come_apart(clutter):
    results = []
    for view, instances in clutter:
        clicks = clicked_ious(instances, view.instance_ids[0])
        assert len(clicks) >= 4                       # most objects of each scene are in view
        results += [(view.name_of(c.object_id), c.iou) for c in clicks]
        # Each object gets its own instance: no two clicked objects select the same one.
        chosen = [select_at_pixel(instances, c.pixel_uv) for c in clicks]
        assert len({id(c) for c in chosen if c is not None}) == len([c for c in chosen if c is not None])
    ious = np.array([r[1] for r in results])
    assert ious.mean() >= 0.75, results
    assert np.median(ious) >= 0.9, results


def test_a_phone_lying_flat_is_found(clutter):
    found = 0
    for view, instances in clutter:
        phone = view.names.index("cell_phone") + 1
        assert view.heights_m[phone - 1] < 0.02                         # thin: under 2 cm tall
        pixel = click_points(view.instance_ids[0]).get(phone)
        if pixel is None:
            continue
        chosen = select_at_pixel(instances, pixel)
        assert chosen is not None
        assert iou(chosen.mask, view.instance_ids[0] == phone) >= 0.8
        assert chosen.class_name == "flat"
        found += 1
    assert found >= 3


def test_classes_mostly_name_the_objects_fairly(clutter):
    right = total = 0
    for view, instances in clutter:
        for c in clicked_ious(instances, view.instance_ids[0]):
            total += 1
            right += c.class_name in EXPECTED_CLASSES[view.name_of(c.object_id)]
    assert right / total >= 0.6


@pytest.fixture(scope="module")
def uniform():
    return [(view, list(scenes.segmented("uniform", i))) for i, view in enumerate(scenes.uniform_views())]


def test_touching_objects_of_one_colour_come_apart_by_geometry(uniform):
    # Every solid has the same colour: only depth jumps and concave creases can separate them.
    ious = []
    for view, instances in uniform:
        assert max(view.gaps_m) < TOUCH_M
        ious += [c.iou for c in clicked_ious(instances, view.instance_ids[0])
                 if view.name_of(c.object_id) in scenes.UNIFORM_SOLIDS]
    assert len(ious) >= 8
    assert np.mean(ious) >= 0.75, ious


def test_a_phone_too_thin_for_depth_is_found_by_its_colour(uniform):
    for view, instances in uniform:
        phone = view.names.index("thin_phone") + 1
        assert view.heights_m[phone - 1] < HEIGHT_MIN_M        # depth alone puts it on the table
        chosen = select_at_pixel(instances, click_points(view.instance_ids[0])[phone])
        assert chosen is not None and chosen.class_name == "flat"
        assert iou(chosen.mask, view.instance_ids[0] == phone) >= 0.8


def test_a_narrow_raised_object_that_depth_cuts_into_crumbs_is_found_by_its_colour():
    # Noise creases run along the toothbrush's narrow top and cut it into pieces smaller than a
    # seed: before its unseeded raised parts were seeded by colour, this click found nothing.
    from services.vision.segmentation import make_segmenter

    view = scenes.toothbrush_from_view_pose_0()
    truth = view.instance_ids[0] == 1
    assert HEIGHT_MIN_M < view.heights_m[0] < 0.02                 # raised, but only just
    (_, pixel), = click_points(view.instance_ids[0]).items()
    chosen = select_at_pixel(make_segmenter().segment_at(view.frames[0], pixel), pixel)
    assert chosen is not None and iou(chosen.mask, truth) >= 0.8

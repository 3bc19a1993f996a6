"""The ``vision/segment`` query over a real router with each backend (sec. 4.2, issue 12): the
service built from its settings segments the clicked object of a burst and votes; a click on the
bare table finds nothing."""
from __future__ import annotations

import numpy as np
import pytest

import services.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from schemas import keys
from schemas.vision import SegmentReply, SegmentRequest
from services.common.client import call
from services.common.config import client_of
from services.common.service import Service
from services.sim.evaluation import look_at
from services.sim.world import SimWorld
from services.vision.segmentation.scoring import click_points, iou
from services.vision.wiring import VisionConfig, build

KEY = keys.VISION_SEGMENT.key("demo")
SCENE, SEED = ["box_long", "mug", "can"], 1
EYE_M, TARGET_M = (0.3, 0.0, 0.5), (0.5, 0.0, 0.0)


@pytest.fixture(scope="module")
def burst():
    with SimWorld() as world:
        world.reset(SEED, SCENE)
        world.move_to(look_at(EYE_M, TARGET_M, world.T_gripper_cam), speed_mps=0.5)
        assert world.run_until_idle()
        frames, ids = world.capture_with_ids(3)
    return [f.to_message() for f in frames], ids[0]


@pytest.mark.parametrize("backend", ["model_free", "learned"])
def test_the_service_segments_the_clicked_object_with_either_backend(router, session, burst, backend):
    frames, ids = burst
    service = Service("vision", VisionConfig(segmenter=backend), client_of(router))
    classes = build(service).segmenter.classes
    with service:
        for k, (u, v) in click_points(ids).items():
            reply = call(session, KEY, SegmentRequest(pixel_uv=(u, v), frames=frames), SegmentReply, timeout_s=60)
            assert reply.found and reply.name in classes, (backend, k, reply.name)
            assert iou(reply.mask.astype(bool), ids == k) > 0.6, (backend, k)
        table = np.argwhere(ids == 0)
        v, u = table[np.argmax(table[:, 0])]                        # the table nearest the camera
        reply = call(session, KEY, SegmentRequest(pixel_uv=(float(u), float(v)), frames=frames), SegmentReply,
                     timeout_s=60)
        assert not reply.found and reply.mask is None


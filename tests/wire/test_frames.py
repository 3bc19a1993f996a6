"""A frame crosses the wire once: rings of frames by id, and one task of the real workflow over a
real router, counting the frames and bytes that reach the GPU box's services (vision, detect)."""
from __future__ import annotations

import time

import numpy as np
import pytest

from schemas import keys
from schemas.driver import ArmState, CaptureRequest, FramesRequest, RGBDBurst
from schemas.errors import ErrorCode, NotFound, RemoteError, Stopped
from schemas.geometry import FRAME_BASE, FRAME_CAMERA, Pose
from schemas.motion import ViewRequest
from schemas.orchestrator import TaskRequest, WorkflowEvent
from schemas.sensing import Intrinsics, RGBDFrame
from schemas.vision import DetectReply, DetectRequest, SceneReply, SceneRequest
from services.common.client import call
from services.common.config import client_of
from services.common.frames import FrameRing, FrameRingSettings, FrameSource
from services.common.service import Service
from services.motion.wiring import MotionConfig
from services.orchestrator.demo import simulated_click
from services.orchestrator.remote import Remote
from services.orchestrator.workflow import REQUIRED_SERVICES, Workflow

import services.detect.wiring as detect_wiring
import services.motion.wiring as motion_wiring
import services.refine.wiring as refine_wiring
import services.vision.wiring as vision_wiring

#: A 640x480 frame on the wire: 0.9 MB of colour and 1.2 MB of depth.
FRAME_BYTES = 640 * 480 * (3 + 4)


def frame(frame_id: str) -> RGBDFrame:
    return RGBDFrame(frame_id=frame_id, camera="hand", source="camera", stamp_s=time.time(),
                     intrinsics=Intrinsics(width_px=8, height_px=6, fx_px=5.0, fy_px=5.0, cx_px=4.0, cy_px=3.0),
                     color_rgb=np.zeros((6, 8, 3), np.uint8), depth_m=np.ones((6, 8), np.float32),
                     T_base_cam=Pose(parent=FRAME_BASE, child=FRAME_CAMERA, position_m=(0, 0, 1),
                                     orientation_xyzw=(0, 0, 0, 1)))


def test_a_ring_keeps_the_last_frames_and_names_the_ids_it_lost():
    ring = FrameRing(FrameRingSettings(capacity=2))
    ring.put([frame("hand/r/1"), frame("hand/r/2"), frame("hand/r/3")])
    assert [f.frame_id for f in ring.get(["hand/r/3", "hand/r/2"])] == ["hand/r/3", "hand/r/2"]
    with pytest.raises(NotFound, match="'hand/r/1'") as lost:
        ring.get(["hand/r/1", "hand/r/3"])
    assert lost.value.detail["frame_ids"] == ["hand/r/1"]
    with pytest.raises(ValueError, match="capacity"):
        FrameRingSettings(capacity=0)


def test_a_source_fetches_only_what_its_ring_lacks_and_only_once():
    upstream = FrameRing()
    upstream.put([frame(f"hand/r/{i}") for i in range(4)])
    asked: list[list[str]] = []
    source = FrameSource(FrameRing(), lambda ids: asked.append(ids) or upstream.get(ids))
    given = frame("local/given")
    got = source.resolve([given, "hand/r/0", "hand/r/1"])
    assert [f.frame_id for f in got] == ["local/given", "hand/r/0", "hand/r/1"] and got[0] is given
    assert [f.frame_id for f in source.resolve(["local/given", "hand/r/1", "hand/r/2"])] == \
        ["local/given", "hand/r/1", "hand/r/2"]
    assert asked == [["hand/r/0", "hand/r/1"], ["hand/r/2"]] and source.fetched == 3


@pytest.fixture(scope="module")
def machines(sim_endpoint, sim):
    """The GPU box's vision and detect, and the wheelchair's refine and motion, in this process."""
    built, services = {}, {}
    for name, wiring, config in (("vision", vision_wiring, vision_wiring.VisionConfig()),
                                 ("detect", detect_wiring, detect_wiring.DetectConfig()),
                                 ("refine", refine_wiring, refine_wiring.RefineConfig()), ("motion", motion_wiring, MotionConfig())):
        service = Service(name, config, client_of(sim_endpoint))
        built[name] = wiring.build(service)
        services[name] = service.start()
    yield services, built
    for service in reversed(list(services.values())):
        service.close()


def test_one_task_sends_each_frame_to_the_gpu_box_once(machines, sim):
    services, built = machines
    vision = built["vision"]
    # Where the user clicks: the largest object seen from view pose 0 (as `hitl demo` does).
    call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=0), ArmState, 30)
    _, pixel, _ = simulated_click(sim, "demo")

    events: list[WorkflowEvent] = []
    remote = Remote(sim, "demo")
    try:
        assert not remote.watch.wait_for(set(REQUIRED_SERVICES), 20)
        # No confirmation comes: the task stops at the confirm stage, after fusion and refinement
        # (a typed error, issue 14).
        with pytest.raises(Stopped, match="no confirmation") as stopped:
            Workflow(remote, events.append).run(TaskRequest(pixel_uv=pixel, confirm_timeout_s=0.05))
    finally:
        remote.close()
    reply = stopped.value.detail
    assert reply["path"] in ("a", "b1"), stopped.value
    stages = {e.stage for e in events if e.status == "done"}
    assert {"scan", "detect", "prepare", "fuse", "refine"} <= stages, stages

    # View 0 and view 1 (path a), or the 5-frame burst and view 1 (b1, segmentation voted over the
    # burst): each came from the camera once, to vision, and detect had view 0 from vision's ring.
    needed = 2 if reply["path"] == "a" else 6
    assert vision.frames.fetched == needed
    assert services["vision"].bytes_out[keys.VISION_FRAMES.key("demo")] > FRAME_BYTES   # view 0, to detect
    # No request to the GPU box carried a frame: ids, pixels and (on b1) the voted mask only.
    into_gpu_box = services["vision"].bytes_in + services["detect"].bytes_in
    assert max(into_gpu_box.values()) < FRAME_BYTES / 4, into_gpu_box


def test_an_unknown_frame_id_is_not_found_naming_it(machines, sim):
    lost = "hand/00000000/999999"
    for key, request, reply_type in ((keys.DETECT_GRASPS.key("demo"), DetectRequest(frame=lost, pixel_uv=(1, 1)), DetectReply),
                                     (keys.VISION_SCENE.key("demo"), SceneRequest(views=[lost], pixel_uv=(1, 1)), SceneReply),
                                     (keys.camera_frames_by_id().key("demo"), FramesRequest(frame_ids=[lost]), RGBDBurst)):
        with pytest.raises(RemoteError) as error:
            call(sim, key, request, reply_type, 30)
        assert error.value.code == ErrorCode.NOT_FOUND and lost in error.value.message, (key, error.value)
    # A frame of a capture is there by id, as it was captured.
    burst = call(sim, keys.camera_capture().key("demo"), CaptureRequest(n_frames=2), RGBDBurst, 30)
    again = call(sim, keys.camera_frames_by_id().key("demo"), FramesRequest(frame_ids=[f.frame_id for f in burst.frames]),
                 RGBDBurst, 30)
    assert [f.frame_id for f in again.frames] == [f.frame_id for f in burst.frames]
    assert len({f.frame_id for f in burst.frames}) == 2
    np.testing.assert_array_equal(again.frames[1].depth_m, burst.frames[1].depth_m)


# -- frames carry their source and stamp, and consumers check them (issue 14, item 3) ------------
def test_frame_trust_refuses_foreign_stale_and_future_frames():
    from schemas.errors import BadRequest
    from services.common.frames import FrameTrust

    trust = FrameTrust(max_age_s=10.0)
    fresh = frame("hand/r/fresh")
    assert trust.problem(fresh) is None
    for bad, why in ((fresh.model_copy(update={"source": "evil"}), "comes from 'evil'"),
                     (fresh.model_copy(update={"stamp_s": time.time() - 60}), "s old"),
                     (fresh.model_copy(update={"stamp_s": time.time() + 60}), "in the future")):
        assert why in trust.problem(bad)
        with pytest.raises(BadRequest, match=why):
            FrameSource(FrameRing(), trust=trust).resolve([bad])
    # A frame kept in a ring ages there: refused once too old, though it was fine when it came.
    source = FrameSource(FrameRing(), trust=trust)
    source.resolve([fresh])
    assert source.resolve(["hand/r/fresh"])[0] is fresh
    source.trust = FrameTrust(max_age_s=1e-6)
    with pytest.raises(BadRequest, match="s old"):
        source.resolve(["hand/r/fresh"])


def test_vision_detect_and_motion_refuse_a_frame_from_an_unexpected_source_or_too_old(machines, sim):
    burst = call(sim, keys.camera_capture().key("demo"), CaptureRequest(n_frames=1), RGBDBurst, 30)
    real = burst.frames[0]
    assert real.source == "camera" and abs(time.time() - real.stamp_s) < 30   # the driver stamps its frames
    forged = real.model_copy(update={"source": "evil", "frame_id": "hand/forged/000001"})
    stale = real.model_copy(update={"stamp_s": real.stamp_s - 3600, "frame_id": "hand/stale/000001"})
    from schemas.motion import AssistRequest, AssistState
    for bad, why in ((forged, "comes from 'evil'"), (stale, "s old")):
        for key, request, reply_type in (
                (keys.DETECT_GRASPS.key("demo"), DetectRequest(frame=bad, pixel_uv=(320, 240)), DetectReply),
                (keys.VISION_SCENE.key("demo"), SceneRequest(views=[bad], pixel_uv=(320, 240)), SceneReply),
                (keys.MOTION_ASSIST.key("demo"), AssistRequest(frame=bad, pixel_uv=(320, 240)), AssistState)):
            with pytest.raises(RemoteError) as error:
                call(sim, key, request, reply_type, 30)
            assert error.value.code == ErrorCode.BAD_REQUEST and why in error.value.message, (key, error.value)

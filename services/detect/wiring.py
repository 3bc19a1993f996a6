"""The detect service's query: ``detect/grasps`` (chapter 5).

A frame given by id comes from the vision service's ring (``vision/frames``, on the same machine),
which fetches it from the camera once for both services (``services/common/frames.py``)."""
from __future__ import annotations

import functools

import numpy as np

from schemas import keys
from schemas.errors import BadRequest
from schemas.geometry import FRAME_BASE, FRAME_GRIPPER, Pose
from schemas.grasp import MAX_OPENING_M, Grasp
from schemas.vision import DetectReply, DetectRequest
from services.common.frames import FrameRing, FrameRingSettings, FrameSource, fetch_over
from services.common.service import Service
from services.detect.antipodal import AntipodalDetector
from services.detect.detector import DetectInputError
from services.detect.filtering import filter_grasps
from services.core.frames import RGBD

DETECTOR = AntipodalDetector()

#: [choice] One task asks for one frame (view 0); two allow a retry without a second fetch.
FRAME_RING = FrameRingSettings(capacity=2)

#: Longest the detect service waits for a frame from the vision service's ring (s).
FRAME_FETCH_TIMEOUT_S = 10.0


def grasps(request: DetectRequest, frames: FrameSource) -> DetectReply:
    frame = RGBD.from_message(frames.resolve([request.frame])[0])
    scene_cam = None
    if request.scene is not None:
        if request.scene.frame != FRAME_BASE:
            raise BadRequest(f"the scene cloud must be in the {FRAME_BASE!r} frame", field="scene.frame")
        T_cam_base = np.linalg.inv(frame.T_base_cam)
        scene_cam = request.scene.points_m @ T_cam_base[:3, :3].T + T_cam_base[:3, 3]
    try:
        detection = DETECTOR.detect_report(frame, request.pixel_uv, scene_points_cam=scene_cam)
    except DetectInputError as exc:
        raise BadRequest(str(exc)) from None
    result = filter_grasps(detection.grasps, frame.T_base_cam)
    found = [Grasp(pose=Pose.from_matrix(g.T_frame_gripper, FRAME_BASE, FRAME_GRIPPER),
                   width_m=min(float(g.width_m), MAX_OPENING_M), score=float(np.clip(g.score, 0, 1)), category=g.category)
             for g in result.best]
    reason = None
    if not found:
        reason = str(detection.reason) if getattr(detection, "reason", None) else "no grasp passed the filters"
    return DetectReply(grasps=found, candidates=len(detection.grasps), reason=reason)


def build(service: Service) -> None:
    frames = FrameSource(FrameRing(FRAME_RING), fetch_over(service, lambda _: keys.VISION_FRAMES, FRAME_FETCH_TIMEOUT_S))
    service.query(keys.DETECT_GRASPS, functools.partial(grasps, frames=frames))

"""The detect service's query: ``detect/grasps`` (chapter 5)."""
from __future__ import annotations

import numpy as np
from pydantic import Field

from schemas import keys
from schemas.errors import BadRequest
from schemas.geometry import FRAME_BASE, FRAME_GRIPPER, Pose
from schemas.grasp import MAX_OPENING_M, Grasp
from schemas.vision import DetectReply, DetectRequest
from services.common.config import ServiceConfig
from services.common.service import Service
from services.core.arm import ArmDescription
from services.detect.antipodal import AntipodalDetector
from services.detect.detector import DetectInputError
from services.detect.filtering import filter_grasps
from services.core.frames import RGBD

DETECTOR = AntipodalDetector()


class DetectConfig(ServiceConfig):
    arm: ArmDescription = Field(default_factory=ArmDescription)
    """The arm whose workspace and reach the grasps must lie in (sec. 5.2)."""


def grasps(request: DetectRequest, arm: ArmDescription = ArmDescription()) -> DetectReply:
    frame = RGBD.from_message(request.frame)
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
    result = filter_grasps(detection.grasps, frame.T_base_cam, arm=arm)
    found = [Grasp(pose=Pose.from_matrix(g.T_frame_gripper, FRAME_BASE, FRAME_GRIPPER),
                   width_m=min(float(g.width_m), MAX_OPENING_M), score=float(np.clip(g.score, 0, 1)), category=g.category)
             for g in result.best]
    reason = None
    if not found:
        reason = str(detection.reason) if getattr(detection, "reason", None) else "no grasp passed the filters"
    return DetectReply(grasps=found, candidates=len(detection.grasps), reason=reason)


def build(service: Service) -> None:
    arm = service.config.arm
    service.query(keys.DETECT_GRASPS, lambda request: grasps(request, arm))

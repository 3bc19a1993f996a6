"""The detect service's query: ``detect/grasps`` (chapter 5). The detector and its filter are
built from the service's settings when it starts (``[detector]`` and ``[filter]``).

A frame given by id comes from the vision service's ring (``vision/frames``, on the same machine),
which fetches it from the camera once for both services (``services/common/frames.py``)."""
from __future__ import annotations


import numpy as np
from pydantic import Field

from schemas import keys
from schemas.errors import BadRequest
from schemas.geometry import FRAME_BASE, FRAME_GRIPPER, Pose
from schemas.grasp import MAX_OPENING_M, Grasp
from schemas.vision import DetectReply, DetectRequest
from services.common.config import ServiceConfig
from services.common.frames import Fetch, FrameRing, FrameRingSettings, FrameSource, FrameTrust, fetch_over
from services.common.service import Service
from services.core.arm import ArmDescription
from services.detect.antipodal import AntipodalConfig, AntipodalDetector
from services.detect.detector import DetectInputError
from services.detect.filtering import FilterConfig, filter_grasps
from services.core.frames import RGBD


class DetectConfig(ServiceConfig):
    detector: AntipodalConfig = Field(default_factory=AntipodalConfig)
    """The antipodal detector (sec. 5.1; each field's source is in services/detect/antipodal.py)."""
    filter: FilterConfig = Field(default_factory=FilterConfig)
    """Algorithm 5.1: per-category workspace limits (``per_category``) and the quality requirement (sec. 5.2)."""
    arm: ArmDescription = Field(default_factory=ArmDescription)
    """The arm whose workspace and reach the grasps must lie in (sec. 5.2)."""
    frame_ring: FrameRingSettings = FrameRingSettings(capacity=2)
    """[choice] One task asks for one frame (view 0); two allow a retry without a second fetch."""
    frame_trust: FrameTrust = Field(default_factory=FrameTrust)
    """Which frames are believed: their source and their age (services/common/frames.py)."""
    frame_fetch_timeout_s: float = Field(10.0, gt=0)
    """Longest the service waits for a frame from the vision service's ring (s)."""


class Detect:
    """``detect/grasps`` with the detector and the filter of the settings."""

    def __init__(self, detector: AntipodalDetector, filter_config: FilterConfig, arm: ArmDescription,
                 frames: FrameSource) -> None:
        self.detector = detector
        self.filter_config = filter_config
        self.arm = arm
        self.frames = frames

    @classmethod
    def from_config(cls, config: DetectConfig, fetch: Fetch | None = None) -> "Detect":
        """``fetch`` gets the frames this service lacks (by id); without one, only frames given in full work."""
        return cls(AntipodalDetector.from_config(config.detector), config.filter, config.arm,
                   FrameSource(FrameRing(config.frame_ring), fetch, config.frame_trust))

    def grasps(self, request: DetectRequest) -> DetectReply:
        frame = RGBD.from_message(self.frames.resolve([request.frame])[0])
        scene_cam = None
        if request.scene is not None:
            if request.scene.frame != FRAME_BASE:
                raise BadRequest(f"the scene cloud must be in the {FRAME_BASE!r} frame", field="scene.frame")
            T_cam_base = np.linalg.inv(frame.T_base_cam)
            scene_cam = request.scene.points_m @ T_cam_base[:3, :3].T + T_cam_base[:3, 3]
        try:
            detection = self.detector.detect_report(frame, request.pixel_uv, scene_points_cam=scene_cam)
        except DetectInputError as exc:
            raise BadRequest(str(exc)) from None
        result = filter_grasps(detection.grasps, frame.T_base_cam, self.filter_config, self.arm)
        found = [Grasp(pose=Pose.from_matrix(g.T_frame_gripper, FRAME_BASE, FRAME_GRIPPER),
                       width_m=min(float(g.width_m), MAX_OPENING_M), score=float(np.clip(g.score, 0, 1)),
                       category=g.category)
                 for g in result.best]
        reason = None
        if not found:
            reason = str(detection.reason) if getattr(detection, "reason", None) else "no grasp passed the filters"
        return DetectReply(grasps=found, candidates=len(detection.grasps), reason=reason)


def build(service: Service) -> Detect:
    config = service.config
    detect = Detect.from_config(config, fetch_over(service, lambda _: keys.VISION_FRAMES, config.frame_fetch_timeout_s))
    service.query(keys.DETECT_GRASPS, detect.grasps)
    return detect

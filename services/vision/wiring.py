"""The vision service's queries: ``vision/segment`` (sec. 4.2), ``vision/scene`` (two-view fusion,
sec. 4.3), ``vision/locate`` (a known object's pose and stored grasps, sec. 4.3) and
``vision/frames`` (its ring of recent frames, for the detect service beside it). The segmenter,
the object database and their thresholds are built from the settings when the service starts.

Requests name frames by themselves or by id; the ids the ring lacks are fetched from the camera
once (``services/common/frames.py``)."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from pydantic import Field, field_validator

from schemas import keys
from schemas.driver import CaptureRequest, RGBDBurst
from schemas.errors import BadRequest, NotFound
from schemas.geometry import FRAME_BASE, FRAME_CAMERA, FRAME_GRIPPER, Plane, Pose
from schemas.grasp import Grasp
from schemas.sensing import FrameOrId, PointCloud, RGBDFrame
from schemas.vision import (VOTING_FRAMES, LocateReply, LocateRequest, ObjectsReply, SceneReply, SceneRequest, SegmentReply,
                            SegmentRequest)
from services.common.client import call
from services.common.config import ServiceConfig
from services.common.frames import FrameRing, FrameRingSettings, FrameSource, FrameTrust, camera_of, fetch_over
from services.common.service import Service
from services.core.frames import RGBD
from services.core.support import SupportPlane
from services.vision.fusion import DEFAULT_FUSION, FusionError, FusionParams, ViewCache, fuse_views
from services.vision.known import AcceptLimits, ObjectDatabase
from services.vision.known.search import find_known_object
from services.vision.object_cloud import ObjectCloudError, object_points_near
from services.vision.segmentation import BACKENDS, DEFAULT_BACKEND, make_segmenter
from services.vision.segmentation.model_free import ModelFreeConfig
from services.vision.segmentation.hybrid import HybridConfig
from services.vision.selection import USER_POINT_RADIUS_PX, select_and_vote

#: The object frame's name in the poses ``vision/locate`` returns.
FRAME_OBJECT = "object"

#: Pixels around the selected one whose depth gives the selected point (a hole at the pixel itself is common).
PIXEL_WINDOW_PX = 5


def selected_point(frame: RGBD, pixel_uv: tuple[float, float]) -> np.ndarray:
    """The 3-D point in B under the selected pixel: the median depth of a small window."""
    check_pixel(frame, pixel_uv)
    h, w = frame.shape
    u, v = (min(int(round(c)), n - 1) for c, n in zip(pixel_uv, (w, h)))
    r = PIXEL_WINDOW_PX // 2
    window = frame.depth_m[max(0, v - r):v + r + 1, max(0, u - r):u + r + 1]
    depths = window[window > 0]
    if depths.size == 0:
        raise BadRequest(f"no depth reading around pixel ({u}, {v})", field="pixel_uv")
    p_cam = frame.deproject(u, v, float(np.median(depths)))
    return frame.T_base_cam[:3, :3] @ p_cam + frame.T_base_cam[:3, 3]


def scene(request: SceneRequest, frames: list[RGBD], cache: ViewCache | None = None,
          params: FusionParams = DEFAULT_FUSION) -> SceneReply:
    """``request.views`` resolved to ``frames``, fused with ``params``."""
    if request.mask is not None and request.mask.shape != frames[0].shape:
        raise BadRequest(f"mask shape {request.mask.shape} differs from the image's {frames[0].shape}", field="mask")
    point = selected_point(frames[0], request.pixel_uv)
    masks = [request.mask] + [None] * (len(frames) - 1) if request.mask is not None else None
    try:
        fused = fuse_views(frames, point, masks=masks, cache=cache, params=params)
        obj = (fused.object_points_base if fused.object_points_base is not None
               else object_points_near(fused.points_base, point, fused.reference.support))
    except FusionError as exc:
        raise BadRequest(str(exc)) from None
    except ObjectCloudError as exc:
        raise NotFound(str(exc), point_base=point.tolist()) from None
    return SceneReply(object=PointCloud(frame=FRAME_BASE, points_m=obj),
                      scene=PointCloud(frame=FRAME_BASE, points_m=fused.points_base, colors_rgb=fused.colors_rgb,
                                       normals=fused.normals_base),
                      point_base=tuple(point), alignment_residual_m=fused.residual_m, support=support_message(fused.reference.support))


def support_message(plane: SupportPlane | None) -> Plane | None:
    """The support plane in B as it travels (``SceneReply.support``)."""
    return None if plane is None else Plane(frame=FRAME_BASE, normal=tuple(plane.normal), offset_m=float(plane.offset_m))


def segment(pixel_uv: tuple[float, float], messages: list[RGBDFrame], segmenter, graspable: list[str],
            radius_px: float = USER_POINT_RADIUS_PX) -> SegmentReply:
    """``vision/segment`` on a resolved burst: each frame segmented at the pixel, the graspable filter,
    the user point and the vote of sec. 4.2."""
    frames = [RGBD.from_message(f) for f in messages]
    check_pixel(frames[0], pixel_uv)
    u, v = pixel_uv
    result = select_and_vote([segmenter.segment_at(f, (u, v)) for f in frames], (u, v), graspable, radius_px)
    frame_id = messages[result.frame_index].frame_id if result.frame_index is not None else None
    return SegmentReply(found=result.found, name=result.class_name, votes=result.votes,
                        mask=result.mask, bbox_px=None if result.instance is None else result.instance.bbox_px,
                        frame_id=frame_id)


class VisionConfig(ServiceConfig):
    graspable: list[str] | None = None
    """Class names the user may pick (the graspable-object list of sec. 4.2); None: every class of
    the chosen backend (``segmenter``)."""
    user_point_radius_px: float = Field(USER_POINT_RADIUS_PX, gt=0, le=500)
    """The closest graspable instance within this many pixels of the user's pixel is selected (sec. 4.2)."""
    segmenter: str = DEFAULT_BACKEND
    """The segmentation backend (services/vision/segmentation: ``BACKENDS``)."""
    model_free: ModelFreeConfig = Field(default_factory=ModelFreeConfig)
    """Thresholds of the ``model_free`` backend (services/vision/segmentation/model_free.py)."""
    hybrid: HybridConfig = Field(default_factory=HybridConfig)
    """When the ``hybrid`` backend lets the learned network's mask override the model-free one
    (services/vision/segmentation/hybrid.py)."""
    learned_weights: Path | None = None
    """The ``learned`` backend's weights file; None: the ones shipped in
    services/vision/segmentation/weights/ (``make train`` writes them)."""
    locate: AcceptLimits = Field(default_factory=AcceptLimits)
    """When a known object's located pose is suggested as accepted (services/vision/known/pose.py)."""
    fusion: FusionParams = Field(default_factory=FusionParams)
    """The two-view fusion of ``vision/scene``: crop, voxel, ICP alignment (services/vision/fusion.py)."""
    object_db: Path | None = None
    """The known-object database folder; None: ``$HITL_OBJECT_DB``, else ``~/.local/share/hitl/objects``."""
    capture_timeout_s: float = Field(10.0, gt=0, le=120)
    """[choice] Longest the service waits for a burst it captures itself: a 30-frame burst renders in
    about 3 s in the simulated world."""

    frame_ring: FrameRingSettings = FrameRingSettings()
    """Recent frames kept by id (those the requests carried or named)."""
    frame_trust: FrameTrust = Field(default_factory=FrameTrust)
    """Which frames are believed: their source and their age (services/common/frames.py)."""

    @field_validator("segmenter")
    @classmethod
    def _known_backend(cls, value: str) -> str:
        if value not in BACKENDS:
            raise ValueError(f"unknown segmentation backend {value!r}; known: {', '.join(sorted(BACKENDS))}")
        return value

    def make_segmenter(self):
        """The configured backend; the model-free one with its thresholds, the learned one with its
        weights, the hybrid with both."""
        if self.segmenter == "model_free":
            return make_segmenter(self.segmenter, config=self.model_free)
        if self.segmenter == "hybrid":
            from services.vision.segmentation.learned import LearnedConfig   # torch: only when asked for

            learned = None if self.learned_weights is None else LearnedConfig(weights=self.learned_weights)
            return make_segmenter(self.segmenter, config=self.hybrid, model_free=self.model_free, learned=learned,
                                  radius_px=self.user_point_radius_px)
        if self.segmenter == "learned" and self.learned_weights is not None:
            return make_segmenter(self.segmenter, weights=self.learned_weights)
        return make_segmenter(self.segmenter)


class Vision:
    def __init__(self, service: Service, config: VisionConfig) -> None:
        self.service = service
        self.config = config
        self.segmenter = config.make_segmenter()
        self.graspable = list(config.graspable) if config.graspable is not None else list(self.segmenter.classes)
        self.objects = ObjectDatabase(config.object_db, accept=config.locate)
        self.frames = FrameSource(FrameRing(config.frame_ring), fetch_over(service, camera_of, config.capture_timeout_s),
                                  config.frame_trust)
        self.views = ViewCache()
        service.query(keys.VISION_SEGMENT, self.segment)
        service.query(keys.VISION_SCENE, self.scene)
        service.query(keys.VISION_LOCATE, self.locate)
        service.query(keys.VISION_OBJECTS, lambda _: ObjectsReply(names=sorted(self.objects.names())))
        service.query(keys.VISION_FRAMES, self.frames.answer)

    def _burst(self, given: list[FrameOrId], n_frames: int) -> list[RGBDFrame]:
        """The request's frames (by id from the ring, or from the camera once), or a burst the service
        captures from the hand camera itself."""
        if given:
            return self.frames.resolve(given)
        burst = call(self.service.session, keys.camera_capture().key(self.config.robot),
                     CaptureRequest(n_frames=n_frames), RGBDBurst, self.config.capture_timeout_s).frames
        self.frames.trust.check(burst)
        self.frames.ring.put(burst)
        return burst

    def scene(self, request: SceneRequest) -> SceneReply:
        return scene(request, [RGBD.from_message(f) for f in self.frames.resolve(request.views)], self.views,
                     self.config.fusion)

    def segment(self, request: SegmentRequest) -> SegmentReply:
        messages = self._burst(request.frames, request.n_frames)
        graspable = request.graspable if request.graspable is not None else self.graspable
        return segment(request.pixel_uv, messages, self.segmenter, graspable, self.config.user_point_radius_px)

    def locate(self, request: LocateRequest) -> LocateReply:
        start = time.perf_counter()
        if request.name not in self.objects:
            known = ", ".join(self.objects.names()) or "none"
            raise NotFound(f"no object {request.name!r} in the object database {self.objects.root} (known: {known}); "
                           f"add it with `python -m services.vision.known add`", field="name")
        obj = self.objects.get(request.name)       # a damaged entry is the service's problem: `internal`
        locator = self.objects.locator(request.name)
        messages = self._burst(request.frames, VOTING_FRAMES)
        frames = [RGBD.from_message(f) for f in messages]
        if request.pixel_uv is not None:
            check_pixel(frames[0], request.pixel_uv)
        if len({f.shape for f in frames}) > 1:
            raise BadRequest("the frames of a burst must have one image size", field="frames")
        search = find_known_object(locator, frames, self.segmenter.segment(frames[0]),
                                   class_name=obj.class_name, pixel_uv=request.pixel_uv,
                                   radius_px=self.config.user_point_radius_px)
        inst = search.instance
        shown = dict(mask=None if inst is None else inst.mask, bbox_px=None if inst is None else inst.bbox_px)
        found = search.result
        if found is None:
            return LocateReply(found=False, reason=search.reason, seconds=time.perf_counter() - start, **shown)
        # ``accepted`` and ``reason`` are the search's: the locator's verdict and the mask coverage.
        T_base_obj = found.T_base_obj               # wire frames always carry T_base_cam
        model = obj.model.points_obj @ T_base_obj[:3, :3].T + T_base_obj[:3, 3]
        grasps = [Grasp(pose=Pose.from_matrix(T_base_obj @ g.T_obj_gripper, FRAME_BASE, FRAME_GRIPPER),
                        width_m=g.width_m, score=found.fitness) for g in obj.grasps]
        return LocateReply(
            found=True, reason=search.reason, T_cam_obj=Pose.from_matrix(found.T_cam_obj, FRAME_CAMERA, FRAME_OBJECT),
            T_base_obj=Pose.from_matrix(T_base_obj, FRAME_BASE, FRAME_OBJECT),
            fitness=found.fitness, rmse_m=found.inlier_rmse_m, see_through=found.see_through,
            vote_share=found.vote_share, frames_agreeing=found.frames_agreeing, accepted=search.accepted,
            grasps=grasps, model=PointCloud(frame=FRAME_BASE, points_m=model), seconds=time.perf_counter() - start,
            **shown)


def check_pixel(frame: RGBD, pixel_uv: tuple[float, float]) -> None:
    h, w = frame.shape
    u, v = pixel_uv
    if not (0 <= u < w and 0 <= v < h):
        raise BadRequest(f"pixel ({u:g}, {v:g}) is outside the {w}x{h} image", field="pixel_uv")


def build(service: Service) -> Vision:
    return Vision(service, service.config)

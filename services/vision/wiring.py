"""The vision service's queries: ``vision/segment`` (sec. 4.2), ``vision/scene`` (two-view fusion,
sec. 4.3); ``vision/locate`` joins when the known-object database lands."""
from __future__ import annotations

import numpy as np

from pydantic import Field

from schemas import keys
from schemas.driver import CaptureRequest, RGBDBurst
from schemas.errors import BadRequest, NotFound
from schemas.geometry import FRAME_BASE
from schemas.sensing import PointCloud
from schemas.vision import SceneReply, SceneRequest, SegmentReply, SegmentRequest
from services.common.client import call
from services.common.config import ServiceConfig
from services.common.service import Service
from services.vision.frames import RGBD
from services.vision.fusion import FusionError, fuse_views
from services.vision.object_cloud import ObjectCloudError, object_points_near
from services.vision.segmentation import make_segmenter
from services.vision.selection import DEFAULT_GRASPABLE, select_and_vote

#: Longest the vision service waits for a burst it captures itself (s).
CAPTURE_TIMEOUT_S = 10.0

#: Pixels around the selected one whose depth gives the selected point (a hole at the pixel itself is common).
PIXEL_WINDOW_PX = 5


def selected_point(frame: RGBD, pixel_uv: tuple[float, float]) -> np.ndarray:
    """The 3-D point in B under the selected pixel: the median depth of a small window."""
    u, v = (int(round(c)) for c in pixel_uv)
    h, w = frame.shape
    if not (0 <= u < w and 0 <= v < h):
        raise BadRequest(f"pixel ({u}, {v}) is outside the {w}x{h} image", field="pixel_uv")
    r = PIXEL_WINDOW_PX // 2
    window = frame.depth_m[max(0, v - r):v + r + 1, max(0, u - r):u + r + 1]
    depths = window[window > 0]
    if depths.size == 0:
        raise BadRequest(f"no depth reading around pixel ({u}, {v})", field="pixel_uv")
    p_cam = frame.deproject(u, v, float(np.median(depths)))
    return frame.T_base_cam[:3, :3] @ p_cam + frame.T_base_cam[:3, 3]


def scene(request: SceneRequest) -> SceneReply:
    frames = [RGBD.from_message(f) for f in request.views]
    if request.mask is not None and request.mask.shape != frames[0].shape:
        raise BadRequest(f"mask shape {request.mask.shape} differs from the image's {frames[0].shape}", field="mask")
    point = selected_point(frames[0], request.pixel_uv)
    masks = [request.mask] + [None] * (len(frames) - 1) if request.mask is not None else None
    try:
        fused = fuse_views(frames, point, masks=masks)
        obj = fused.object_points_base if fused.object_points_base is not None else object_points_near(fused.points_base, point)
    except FusionError as exc:
        raise BadRequest(str(exc)) from None
    except ObjectCloudError as exc:
        raise NotFound(str(exc), point_base=point.tolist()) from None
    return SceneReply(object=PointCloud(frame=FRAME_BASE, points_m=obj),
                      scene=PointCloud(frame=FRAME_BASE, points_m=fused.points_base, colors_rgb=fused.colors_rgb,
                                       normals=fused.normals_base),
                      point_base=tuple(point), alignment_residual_m=fused.residual_m)


class VisionConfig(ServiceConfig):
    graspable: list[str] = Field(default_factory=lambda: list(DEFAULT_GRASPABLE))
    """Class names the user may pick (the graspable-object list of sec. 4.2)."""
    segmenter: str = "model_free"
    """The segmentation backend (services/vision/segmentation)."""


class Vision:
    def __init__(self, service: Service, config: VisionConfig) -> None:
        self.service = service
        self.config = config
        self.segmenter = make_segmenter(config.segmenter)
        service.query(keys.VISION_SEGMENT, self.segment)
        service.query(keys.VISION_SCENE, scene)

    def segment(self, request: SegmentRequest) -> SegmentReply:
        messages = request.frames or call(self.service.session, keys.camera_capture().key(self.config.robot),
                                          CaptureRequest(n_frames=request.n_frames), RGBDBurst, CAPTURE_TIMEOUT_S).frames
        frames = [RGBD.from_message(f) for f in messages]
        h, w = frames[0].shape
        u, v = request.pixel_uv
        if not (0 <= u < w and 0 <= v < h):
            raise BadRequest(f"pixel ({u:g}, {v:g}) is outside the {w}x{h} image", field="pixel_uv")
        graspable = request.graspable if request.graspable is not None else self.config.graspable
        result = select_and_vote([self.segmenter.segment(f) for f in frames], (u, v), graspable)
        frame = messages[result.frame_index] if result.frame_index is not None else None
        return SegmentReply(found=result.found, name=result.class_name, votes=result.votes,
                            mask=result.mask, bbox_px=None if result.instance is None else result.instance.bbox_px,
                            frame=frame)


def build(service: Service) -> Vision:
    return Vision(service, service.config)

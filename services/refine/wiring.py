"""The refine service's queries: the thin layer between Zenoh and the algorithm modules. The
refinement's thresholds and the quality measure's values come from the settings (``[refinement]``,
``[refinement.quality]``)."""
from __future__ import annotations

import functools
import math

import numpy as np
from pydantic import Field

from schemas import keys
from schemas.errors import BadRequest
from schemas.geometry import FRAME_BASE, FRAME_GRIPPER, Pose
from schemas.grasp import Grasp
from schemas.quality import (MAX_POSES_PER_REQUEST, CollisionBox, QualityReply, QualityRequest, QualitySummary,
                             RefineReply, RefineRequest, StagePose)
from services.core.arm import PREGRASP_DISTANCE_M, ArmDescription
from services.core.gripper import GRIPPER
from services.core.support import SupportPlane
from services.common.config import ServiceConfig
from services.common.service import Service
from services.refine import refinement
from services.refine.quality import QualityInputError, evaluate_batch
from services.refine.refinement import DEFAULT_PARAMS, RefinementParams
from services.refine.refinement.finetune import QualityReport


class RefineConfig(ServiceConfig):
    refinement: RefinementParams = Field(default_factory=RefinementParams)
    """Chapter 6's tunable thresholds and, in ``quality``, chapter 3's (services/refine/*/params.py)."""
    arm: ArmDescription = Field(default_factory=ArmDescription)
    """The arm (deploy/arm.toml): its pre-grasp distance is the approach the collision check sweeps."""


def quality(request: QualityRequest, params: RefinementParams = DEFAULT_PARAMS) -> QualityReply:
    """``refine/quality``: score every pose of the request on its silhouette."""
    if len(request.poses_px) > MAX_POSES_PER_REQUEST:
        raise BadRequest(f"at most {MAX_POSES_PER_REQUEST} poses per request, got {len(request.poses_px)}",
                         field="poses_px", value=len(request.poses_px))
    try:
        result = evaluate_batch(request.silhouette, request.poses_px, request.open_width_px,
                                request.finger_width_px, request.n_lines, params.quality)
    except QualityInputError as exc:
        # The library names its argument `poses`; on the wire the field is `poses_px`.
        field = exc.field.replace("poses", "poses_px", 1) if exc.field.startswith("poses") else exc.field
        raise BadRequest(str(exc).replace(exc.field, field, 1), field=field, value=str(exc.value)) from None
    lines = {"grasp_point_px": result.grasp_point_px, "contact": result.contact, "normal": result.normal}
    return QualityReply(score=result.score, collision=result.collision, missing=result.missing,
                        features=result.features, feature_scores=result.feature_scores,
                        translation_px=result.translation_px, line_offset_px=result.line_offset_px,
                        **(lines if request.with_lines else {}))


def _summary(report: QualityReport | None) -> QualitySummary | None:
    if report is None:
        return None
    features = {k: (float(v) if math.isfinite(v) else None) for k, v in report.features.items()}
    return QualitySummary(score=float(report.score), collision=bool(report.collision), missing=bool(report.missing),
                          features=features)


def collision_boxes_in_base(T_base_gripper: np.ndarray) -> list[CollisionBox]:
    R, p = T_base_gripper[:3, :3], T_base_gripper[:3, 3]
    return [CollisionBox(name=name, corners_base=box.corners() @ R.T + p) for name, box in GRIPPER.collision_boxes().items()]


def _grasp(T_base_gripper: np.ndarray, score: float, category: str | None) -> Grasp:
    return Grasp(pose=Pose.from_matrix(T_base_gripper, FRAME_BASE, FRAME_GRIPPER), width_m=GRIPPER.stroke_m,
                 score=min(1.0, max(0.0, score)), category=category)


def grasp(request: RefineRequest, params: RefinementParams = DEFAULT_PARAMS,
          approach_sweep_m: float = PREGRASP_DISTANCE_M) -> RefineReply:
    """``refine/grasp``: the chapter-6 refinement of the request's grasp (or the default top-down one)."""
    for name, cloud in (("object", request.object), ("scene", request.scene)):
        if cloud is not None and cloud.frame != FRAME_BASE:
            raise BadRequest(f"the {name} cloud must be in the {FRAME_BASE!r} frame, got {cloud.frame!r}", field=f"{name}.frame")
    if request.grasp is not None and request.grasp.pose.parent != FRAME_BASE:
        raise BadRequest(f"the grasp must be in the {FRAME_BASE!r} frame", field="grasp.pose.parent")
    mask = None
    if request.silhouette is not None:
        s = request.silhouette
        mask = refinement.CameraMask(mask=s.mask, K=s.intrinsics.matrix(), T_base_cam=s.T_base_cam.matrix())
    support = None
    if request.support is not None:
        if request.support.frame != FRAME_BASE:
            raise BadRequest(f"the support plane must be in the {FRAME_BASE!r} frame, got {request.support.frame!r}",
                             field="support.frame")
        support = SupportPlane(np.asarray(request.support.normal, dtype=np.float64), request.support.offset_m, 1.0)
    obj = request.object.points_m.astype(np.float64)
    scene = None if request.scene is None else request.scene.points_m.astype(np.float64)
    try:
        T_initial = (request.grasp.pose.matrix() if request.grasp is not None
                     else refinement.default_top_down_grasp(obj, silhouette=mask))
        result = refinement.refine_grasp(T_initial, obj, scene, mask, params=params, approach_sweep_m=approach_sweep_m,
                                         support=support)
    except refinement.RefinementInputError as exc:
        raise BadRequest(str(exc), field=exc.field) from None
    category = request.grasp.category if request.grasp is not None else "top-down (default)"
    initial_score = request.grasp.score if request.grasp is not None else 0.0
    after = _summary(result.quality_after)
    stage_s = result.timings_s
    return RefineReply(
        initial=_grasp(T_initial, initial_score, category),
        refined=_grasp(result.T_base_refined, after.score if after else 0.0, category),
        stages=[StagePose(stage=name, pose=Pose.from_matrix(T, FRAME_BASE, FRAME_GRIPPER), seconds=stage_s.get(name, 0.0))
                for name, T in result.stage_poses.items()],
        quality_before=_summary(result.quality_before), quality_after=after,
        warnings=[str(w) for w in result.warnings], collision_points=result.collision_points,
        boxes_initial=collision_boxes_in_base(T_initial), boxes_refined=collision_boxes_in_base(result.T_base_refined),
        total_s=stage_s.get("total", 0.0), kept_initial=None if result.kept_initial is None else str(result.kept_initial))


def build(service: Service) -> None:
    params = service.config.refinement
    service.query(keys.QUALITY, functools.partial(quality, params=params))
    service.query(keys.REFINE_GRASP, functools.partial(grasp, params=params,
                                                       approach_sweep_m=service.config.arm.pregrasp_distance_m))

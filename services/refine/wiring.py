"""The refine service's queries: the thin layer between Zenoh and the algorithm modules."""
from __future__ import annotations

from schemas import keys
from schemas.errors import BadRequest
from schemas.quality import MAX_POSES_PER_REQUEST, QualityReply, QualityRequest
from services.common.service import Service
from services.refine.quality import QualityInputError, evaluate_batch


def quality(request: QualityRequest) -> QualityReply:
    """``refine/quality``: score every pose of the request on its silhouette."""
    if len(request.poses_px) > MAX_POSES_PER_REQUEST:
        raise BadRequest(f"at most {MAX_POSES_PER_REQUEST} poses per request, got {len(request.poses_px)}",
                         field="poses_px", value=len(request.poses_px))
    try:
        result = evaluate_batch(request.silhouette, request.poses_px, request.open_width_px,
                                request.finger_width_px, request.n_lines)
    except QualityInputError as exc:
        # The library names its argument `poses`; on the wire the field is `poses_px`.
        field = exc.field.replace("poses", "poses_px", 1) if exc.field.startswith("poses") else exc.field
        raise BadRequest(str(exc).replace(exc.field, field, 1), field=field, value=str(exc.value)) from None
    lines = {"grasp_point_px": result.grasp_point_px, "contact": result.contact, "normal": result.normal}
    return QualityReply(score=result.score, collision=result.collision, missing=result.missing,
                        features=result.features, feature_scores=result.feature_scores,
                        translation_px=result.translation_px, line_offset_px=result.line_offset_px,
                        **(lines if request.with_lines else {}))


def build(service: Service) -> None:
    service.query(keys.QUALITY, quality)

"""Grasp pose refinement of the dissertation's chapter 6: direction, coarse projection adjustment,
depth and quality finetuning, as one call.

    from services.refine.refinement import refine_grasp
    result = refine_grasp(T_base_grasp, object_points_base, scene_points_base)
    result.T_base_refined, result.stage_poses, result.quality_after.score, result.warnings

Pure numpy / SciPy / OpenCV / scikit-image: no Zenoh here.
"""
from .inputs import RefinementInputError
from .params import DEFAULT_PARAMS, RefinementParams
from .pipeline import collision_points, default_top_down_grasp, refine_grasp
from .result import STAGES, RefinementResult, RefinementWarning
from .silhouette import CameraMask, Silhouette

__all__ = [
    "DEFAULT_PARAMS",
    "STAGES",
    "CameraMask",
    "RefinementInputError",
    "RefinementParams",
    "RefinementResult",
    "RefinementWarning",
    "Silhouette",
    "collision_points",
    "default_top_down_grasp",
    "refine_grasp",
]

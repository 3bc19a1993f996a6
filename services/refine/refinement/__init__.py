"""Grasp pose refinement of the dissertation's chapter 6: direction, coarse projection adjustment,
depth and quality finetuning, as one call.

    from services.refine.refinement import refine_grasp
    result = refine_grasp(T_base_grasp, object_points_base, scene_points_base)
    result.T_base_refined, result.stage_poses, result.quality_after.score, result.warnings,
    result.kept_initial   # why the initial grasp came back unrefined (None when refined)

Pure numpy / SciPy / OpenCV / scikit-image: no Zenoh here.
"""
from .inputs import RefinementInputError
from .params import DEFAULT_PARAMS, RefinementParams
from .pipeline import collision_points, default_top_down_grasp, refine_grasp
from .result import STAGES, KeptInitial, RefinementResult, RefinementWarning
from .silhouette import CameraMask, Silhouette

__all__ = [
    "DEFAULT_PARAMS",
    "STAGES",
    "CameraMask",
    "KeptInitial",
    "RefinementInputError",
    "RefinementParams",
    "RefinementResult",
    "RefinementWarning",
    "Silhouette",
    "collision_points",
    "default_top_down_grasp",
    "refine_grasp",
]

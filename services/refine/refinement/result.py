"""What ``refine_grasp`` returns: the refined pose, every stage's pose and findings, the quality
before and after, warnings and timings."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from .coarse import CoarseResult
from .depth import DepthResult
from .direction import DirectionResult
from .finetune import FinetuneResult, QualityReport
from .silhouette import Silhouette

STAGES = ("initial", "direction", "coarse", "depth", "finetune", "final")
"""Keys of ``RefinementResult.stage_poses``, in order (eq. 6.2: I, DR, PC, DP, PF; 'final' after the
cloud-based safety tuning of sec. 6.4.2)."""


class RefinementWarning(StrEnum):
    """Why a refined pose deserves the user's attention (they travel as these strings)."""

    FAR_FROM_OBJECT = "far_from_object"
    """No object point near the grasp (``RefinementParams.max_grasp_to_object_m``): the pose is returned unchanged."""
    NON_FINITE_POINTS = "non_finite_points"
    """Cloud rows with NaN or inf were left out."""
    NO_SURFACE_DATA = "no_surface_data"
    """Sec. 6.1: no approach or contact surface in the ROI; the grasp direction is kept."""
    NO_GRASP_REGION_POINTS = "no_grasp_region_points"
    """Sec. 6.2: no object point between the fingers; roll and x are kept (only y may change)."""
    NO_DEPTH_DATA = "no_depth_data"
    """Sec. 6.3: no object point ahead of the palm between the fingers; the depth is kept."""
    DEPTH_LIMITED = "depth_limited"
    """Sec. 6.3: a collision limit (palm or fingertips) stopped the gripper before d_gd."""
    SHALLOW_GRASP = "shallow_grasp"
    """Sec. 6.3: the fingertips cannot reach the object's nearest point without a collision:
    the grasp may close on nothing."""
    NO_SILHOUETTE = "no_silhouette"
    """Sec. 6.4.1: no silhouette in the grasp plane; the quality finetuning was skipped."""
    LOW_QUALITY = "low_quality"
    """Algorithm 6.2 found no pose scoring above 0.95 ("warn the user about the possibility of
    low-quality grasp pose")."""
    COLLISION = "collision"
    """Points remain inside the refined pose's finger, housing or forearm boxes, or they dip below
    the support plane."""
    BACKED_OFF = "backed_off"
    """The refined pose collided; the latest stage pose that does not is returned instead."""


class KeptInitial(StrEnum):
    """Why the initial grasp came back unrefined: the object data cannot support a refinement, and a
    grasp moved on no evidence closes on nothing where the detector's grasp held (issue 13, defect 5).
    They travel as these strings (``RefineReply.kept_initial``)."""

    FAR_FROM_OBJECT = "far_from_object"
    """No object point near the grasp (``RefinementParams.max_grasp_to_object_m``): no ROI reaches it."""
    TOO_FEW_OBJECT_POINTS = "too_few_object_points"
    """The object cloud holds fewer than ``RefinementParams.min_refinable_points`` points (a fragment)."""
    NO_SURFACE_DATA = "no_surface_data"
    """Sec. 6.1 found neither the approach surface nor a contact surface around the grasp: the cloud
    does not show the part the gripper would close on, so no later stage has it either."""


@dataclass(frozen=True)
class RefinementResult:
    T_base_refined: np.ndarray
    """(4, 4) the refined grasp T_base_gripper (^B T_R of eq. 6.1)."""
    stage_poses: dict[str, np.ndarray]
    """(4, 4) pose after each stage, keys STAGES; a skipped stage repeats the previous pose."""
    quality_before: QualityReport | None
    """The initial pose on its own silhouette; None when it has none (e.g. far too shallow)."""
    quality_after: QualityReport | None
    """The refined pose on the finetuning's silhouette; None when there was none."""
    warnings: tuple[RefinementWarning, ...]
    timings_s: dict[str, float]
    """Wall time of each stage and 'total', seconds."""
    collision_points: int
    """Object and obstacle points inside the refined pose's collision boxes."""
    final_tuning_kept: bool
    """The final cloud-based tuning (sec. 6.4.2) was kept; False when it would have lowered the
    score without removing a collision (then the finetuned pose is the result)."""
    direction: DirectionResult | None = None
    coarse: CoarseResult | None = None
    depth: DepthResult | None = None
    finetune: FinetuneResult | None = None
    final_tuning: CoarseResult | None = None
    silhouette: Silhouette | None = None
    """The silhouette the finetuning and ``quality_after`` used (in the depth-refined pose's plane)."""
    silhouette_before: Silhouette | None = None
    """The initial pose's silhouette (``quality_before``)."""
    kept_initial: KeptInitial | None = None
    """Why the initial grasp was returned unrefined (every stage pose is the initial one); None when
    the stages ran."""

    @property
    def T_base_initial(self) -> np.ndarray:
        return self.stage_poses["initial"]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: arrays as lists, NaN and inf as None; silhouette images left out."""
        doc = {
            "T_base_refined": self.T_base_refined,
            "stage_poses": self.stage_poses,
            "quality_before": self.quality_before,
            "quality_after": self.quality_after,
            "warnings": [str(w) for w in self.warnings],
            "timings_s": self.timings_s,
            "collision_points": self.collision_points,
            "final_tuning_kept": self.final_tuning_kept,
            "direction": self.direction,
            "coarse": self.coarse,
            "depth": self.depth,
            "finetune": self.finetune,
            "final_tuning": self.final_tuning,
            "kept_initial": None if self.kept_initial is None else str(self.kept_initial),
        }
        return _plain(doc)


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value

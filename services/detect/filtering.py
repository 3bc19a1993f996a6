"""Grasp pose filtering of dissertation sec. 5.2 (Algorithm 5.1, Table 5.3).

For each detected grasp: transform it to the robot base frame (eq. 5.4), take its grasp direction
vector - the z axis of the gripper frame, eq. (5.5) - and find its main category from z_d and, for
the angled-down, side and angled-up main categories, its sub-category from y_d / x_d (Table 5.2,
the Cartesian form of Table 5.1 through eqs. 5.1-5.3). Then, per category, drop the grasps outside
that category's workspace limits and keep the one with the best score. The workspace limits are
the arm's (``services/core/arm.py``: its box and reach), narrowed per category where measured.

The object frame O of Fig. 5.3 is the base frame B translated to the selected point; directions are
the same in both, so the categories are computed from directions in B.

Directions with x_d < 0 (approaching back towards the robot base) have an azimuth outside Table
5.1's [-90 deg, 90 deg]; the dissertation defines no sub-category for them, so an angled or side
grasp pointing that way is left uncategorized and dropped (counted in ``FilterResult``).
Top-down and bottom-up grasps need no sub-category (sec. 5.2: near the singularity phi has little effect).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from schemas.geometry import FRAME_BASE, FRAME_CAMERA
from services.core.arm import ArmDescription, WorkspaceBox
from services.detect.detector import GraspCandidate

# --- Table 5.1: the categories by zenith theta and azimuth phi (degrees) -----------------------------
MAIN_CATEGORIES_THETA_DEG: tuple[tuple[str, float, float], ...] = (
    ("bottom-up", 0.0, 10.0),        # [0, 10)
    ("angled-up", 10.0, 80.0),       # [10, 80)
    ("side", 80.0, 100.0),           # [80, 100)
    ("angled-down", 100.0, 170.0),   # [100, 170)
    ("top-down", 170.0, 180.0),      # [170, 180]
)
"""Table 5.1, zenith row: (main category, lower, upper) with the interval [lower, upper), the last closed."""

SUB_CATEGORIES_PHI_DEG: tuple[tuple[str, float, float], ...] = (
    ("I", -90.0, -54.0),             # [-90, -54)
    ("II", -54.0, -18.0),            # [-54, -18)
    ("III", -18.0, 18.0),            # [-18, 18)
    ("IV", 18.0, 54.0),              # [18, 54)
    ("V", 54.0, 90.0),               # [54, 90]
)
"""Table 5.1, azimuth row: (sub-category, lower, upper), [lower, upper), the last closed."""

# --- Table 5.2: the same categories by the Cartesian direction vector (x_d, y_d, z_d) ----------------
MAIN_CATEGORIES_Z: tuple[tuple[str, float, float], ...] = (
    ("bottom-up", 1.0, 0.985),       # [1, 0.985)
    ("angled-up", 0.985, 0.174),     # [0.985, 0.174)
    ("side", 0.174, -0.174),         # [0.174, -0.174)
    ("angled-down", -0.174, -0.985),  # [-0.174, -0.985)
    ("top-down", -0.985, -1.0),      # [-0.985, -1]
)
"""Table 5.2, z_d row as printed: (main category, from, to), z_d in (to, from] (the first includes 1,
the last includes -1): cos(theta) of Table 5.1's bounds rounded to 3 decimals."""

SUB_CATEGORIES_YX: tuple[tuple[str, float, float], ...] = (
    ("I", -math.inf, -1.376),        # (-inf, -1.376)
    ("II", -1.376, -0.325),          # [-1.376, -0.325)
    ("III", -0.325, 0.325),          # [-0.325, 0.325)
    ("IV", 0.325, 1.376),            # [0.325, 1.376)
    ("V", 1.376, math.inf),          # [1.376, inf)
)
"""Table 5.2, y_d / x_d row as printed: (sub-category, lower, upper), [lower, upper): tan(phi) of
Table 5.1's bounds rounded to 3 decimals."""

MAIN_WITH_SUBCATEGORIES = ("angled-up", "side", "angled-down")
"""Algorithm 5.1 line 4: only these main categories have sub-categories."""

#: Every category label Algorithm 5.1 can produce, e.g. ``top-down``, ``side-III``, ``angled-down-V``.
CATEGORY_LABELS: tuple[str, ...] = tuple(
    f"{main}-{sub}" if main in MAIN_WITH_SUBCATEGORIES else main
    for main, _, _ in MAIN_CATEGORIES_Z
    for sub in ([s for s, _, _ in SUB_CATEGORIES_YX] if main in MAIN_WITH_SUBCATEGORIES else [None]))


def category_label(main: str, sub: str | None) -> str:
    return main if sub is None else f"{main}-{sub}"


def main_category(z_d: np.ndarray) -> np.ndarray:
    """Table 5.2, z_d row: the main category of each direction's z coordinate, (N,) str."""
    z = np.clip(np.asarray(z_d, float), -1.0, 1.0)
    out = np.empty(z.shape, dtype=object)
    for name, upper, lower in MAIN_CATEGORIES_Z:
        # (lower, upper], with the top-down row closed at -1 as well
        sel = (z <= upper) & ((z > lower) | (lower == -1.0))
        out[sel & np.equal(out, None)] = name
    return out


def sub_category(x_d: np.ndarray, y_d: np.ndarray) -> np.ndarray:
    """Table 5.2, y_d / x_d row: the sub-category, (N,) str, or None where x_d < 0 (azimuth outside
    Table 5.1's [-90, 90] deg: no sub-category is defined). x_d = 0 gives y_d / x_d = +-inf (I or V)."""
    x, y = np.asarray(x_d, float), np.asarray(y_d, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(x > 0, y / np.where(x > 0, x, 1.0), np.copysign(np.inf, y))
    out = np.empty(x.shape, dtype=object)
    for name, lower, upper in SUB_CATEGORIES_YX:
        sel = (ratio >= lower) & ((ratio < upper) | (upper == math.inf))
        out[sel] = name
    out[(x < 0) | ((x == 0) & (y == 0))] = None
    return out


def categorize(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Algorithm 5.1 lines 3-6 for unit direction vectors (N, 3) in the base (= object) frame:
    (main categories, sub-categories or None)."""
    d = np.atleast_2d(np.asarray(directions, float))
    main = main_category(d[:, 2])
    sub = sub_category(d[:, 0], d[:, 1])
    sub[~np.isin(main, MAIN_WITH_SUBCATEGORIES)] = None
    return main, sub


# --- eq. (5.4) ------------------------------------------------------------------------------------------


def camera_in_base(T_base_gripper: np.ndarray, T_gripper_cam: np.ndarray) -> np.ndarray:
    """^B T_C = ^B T_G ^G T_C: the hand camera in the base frame at capture (the first two factors
    of eq. 5.4; ^G T_C is the extrinsic calibration of ch. 4)."""
    return np.asarray(T_base_gripper, float) @ np.asarray(T_gripper_cam, float)


def grasps_to_base(T_cam_grasp: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
    """Eq. (5.4): ^B T_g = (^B T_G ^G T_C) ^C T_g for grasps (N, 4, 4) or (4, 4)."""
    return np.matmul(np.asarray(T_base_cam, float), np.asarray(T_cam_grasp, float))


def direction_vectors(T_base_grasp: np.ndarray) -> np.ndarray:
    """Eq. (5.5): [x_d, y_d, z_d] = [T_02, T_12, T_22], the approach z_G in the base frame."""
    return np.asarray(T_base_grasp)[..., :3, 2]


# --- workspace limits -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FilterConfig:
    """Per-category workspace limits (sec. 5.2) and the quality requirement.

    Every grasp must lie within the arm's workspace box and reach (the ``ArmDescription`` passed to
    :func:`filter_grasps`). The dissertation measured a separate box per category with the
    gripper's orientation fixed; no such measurement exists for this arm yet, so no category is
    narrowed by default - set ``per_category`` (label -> box in B, e.g. ``{"side-I": {"lo_m":
    [...], "hi_m": [...]}}``) from measurements on the real arm; a grasp must then lie in both.
    """

    per_category: dict[str, WorkspaceBox] = field(default_factory=dict)
    """[diss. 5.2] category label -> the box its grasps must also lie in (base frame B, m)."""
    min_score: float = 0.0
    """Grasps scoring below this are dropped (sec. 5.2: "do not meet the quality requirement");
    [choice] 0: Algorithm 5.1 itself only keeps the best per category."""

    def __post_init__(self) -> None:
        unknown = sorted(set(self.per_category) - set(CATEGORY_LABELS))
        if unknown:
            raise ValueError(f"per_category has unknown category labels {unknown}; known: {', '.join(CATEGORY_LABELS)}")
        if not all(isinstance(box, WorkspaceBox) for box in self.per_category.values()):
            raise ValueError("per_category values must be WorkspaceBox (lo_m, hi_m)")
        if not 0.0 <= self.min_score <= 1.0:
            raise ValueError(f"min_score must be in [0, 1], got {self.min_score!r}")

    def allowed(self, label: str, positions_base_m: np.ndarray, arm: ArmDescription) -> np.ndarray:
        """(N,) whether grasps of category ``label`` at these positions of G may be kept."""
        ok = arm.reachable(positions_base_m)
        box = self.per_category.get(label)
        return ok if box is None else ok & box.contains(positions_base_m)


# --- Algorithm 5.1 --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CategorizedGrasp:
    """A grasp with its direction category, in the frame it was categorized in."""

    T_frame_gripper: np.ndarray
    """(4, 4) pose of G in ``frame`` (the base frame after eq. 5.4)."""
    frame: str
    width_m: float
    score: float
    direction: np.ndarray
    """(3,) [x_d, y_d, z_d] of eq. (5.5)."""
    main_category: str
    sub_category: str | None
    candidate: GraspCandidate
    """The detection it came from (pose in the camera frame)."""

    @property
    def category(self) -> str:
        return category_label(self.main_category, self.sub_category)


@dataclass(frozen=True)
class FilterResult:
    """Output of Algorithm 5.1."""

    best: list[CategorizedGrasp]
    """The best grasp of each category that has one inside its workspace, best score first."""
    categorized: list[CategorizedGrasp] = field(default_factory=list)
    """Every categorized grasp (before the workspace and quality filters), in input order."""
    uncategorized: int = 0
    """Grasps whose direction has no category (x_d < 0 for angled and side: see the module docstring)."""
    outside_workspace: int = 0
    below_min_score: int = 0

    def best_by_category(self) -> dict[str, CategorizedGrasp]:
        return {g.category: g for g in self.best}


def filter_grasps(candidates: Sequence[GraspCandidate], T_base_cam: np.ndarray,
                  config: FilterConfig = FilterConfig(), arm: ArmDescription = ArmDescription()) -> FilterResult:
    """Algorithm 5.1 on grasps detected in the camera frame of a frame taken at ``T_base_cam``,
    within ``arm``'s workspace."""
    if len(candidates) == 0:
        return FilterResult(best=[])
    T_cam = np.stack([c.T_cam_gripper for c in candidates])
    T_base = grasps_to_base(T_cam, T_base_cam)                                     # lines 1-2, eq. (5.4)
    main, sub = categorize(direction_vectors(T_base))                              # lines 3-6
    return _select(candidates, T_base, FRAME_BASE, main, sub, config, arm)


def filter_grasps_without_base(candidates: Sequence[GraspCandidate], up_cam: np.ndarray,
                               config: FilterConfig = FilterConfig()) -> FilterResult:
    """Algorithm 5.1 for a recording without camera poses: the main category from the angle to
    ``up_cam`` (the support's normal in C, which stands in for the base z axis); no sub-category
    (the robot's forward axis is unknown) and no workspace limits (they are in the base frame).
    Poses stay in the camera frame."""
    if len(candidates) == 0:
        return FilterResult(best=[])
    T_cam = np.stack([c.T_cam_gripper for c in candidates])
    up = np.asarray(up_cam, float) / np.linalg.norm(up_cam)
    main = main_category(direction_vectors(T_cam) @ up)
    sub = np.full(len(candidates), None, dtype=object)
    return _select(candidates, T_cam, FRAME_CAMERA, main, sub, config, None)


def _select(candidates: Sequence[GraspCandidate], T_frame: np.ndarray, frame: str, main: np.ndarray,
            sub: np.ndarray, config: FilterConfig, arm: ArmDescription | None) -> FilterResult:
    """Algorithm 5.1 lines 8-11: per category, drop poses outside its workspace, keep the best.
    Without a base frame (``arm`` None) there are no sub-categories to require and no workspace to check."""
    with_base = arm is not None
    d = direction_vectors(T_frame)
    categorized = [CategorizedGrasp(T_frame[i], frame, c.width_m, c.score, d[i], main[i], sub[i], c)
                   for i, c in enumerate(candidates)
                   if not with_base or main[i] not in MAIN_WITH_SUBCATEGORIES or sub[i] is not None]
    uncategorized = len(candidates) - len(categorized)
    best: dict[str, CategorizedGrasp] = {}
    outside = low = 0
    for g in categorized:
        if with_base and not config.allowed(g.category, g.T_frame_gripper[:3, 3], arm)[0]:
            outside += 1
            continue
        if g.score < config.min_score:
            low += 1
            continue
        if g.category not in best or g.score > best[g.category].score:
            best[g.category] = g
    ranked = sorted(best.values(), key=lambda g: -g.score)
    return FilterResult(best=ranked, categorized=categorized, uncategorized=uncategorized,
                        outside_workspace=outside, below_min_score=low)

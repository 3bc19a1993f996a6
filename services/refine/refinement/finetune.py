"""Grasp quality measure-based refinement (dissertation sec. 6.4.2, Algorithm 6.2).

The pose projection parameters (x, y, theta_z) are tuned on the silhouette with the chapter-3
quality measure: the skeleton points are visited by their distance to the pose, the best grasp
near each is found, and the search stops at a score above 0.95 or, with a warning, after 100
points (``RefinementParams.score_threshold``, ``.max_skeleton_iterations``).

'Find the best grasp near point' (line 7) is not spelled out; here [choice]: two rolls are tried at
the point, the pose's own and the one across the skeleton there; each is moved by its translation
predictor (to the middle of its primary contacts) and turned by its rotation predictor (the object
would turn by R_r in the predicted sense, so the gripper turns that way first), ``near_point_rounds``
times, and the best-scoring pose seen is the point's grasp (sec. 6.4.2: "the grasp pose parameters
are adjusted based on the object translation and rotation features").

As the flowchart of Fig. 6.12, the input pose is scored first and returned as it is when it scores
above the threshold. Algorithm 6.2 starts from "best score := 0", so it could return a pose worse
than its input; here [choice] the input pose goes through the same near-point search and sets the
starting best, so the stage never lowers the score. The skeleton points are scored in a few
vectorized batches (``RefinementParams.skeleton_chunks``); the visiting order and stopping rule are those of the loop.

Wall pinches [choice]: a pose that closes on less than ``Gripper2F85.min_pinched_wall_m`` with a finger
inside the object's opening (a hole of the silhouette: the inside of a cup seen from above) scores
0 here, as a collision does. Chapter 3's measure sees a thin wall as an ideal bar (flat, parallel,
centred: 0.99), and Algorithm 6.2 walked from a cup's centre onto its rim: 4.7 mm closed, the cup
tilted and dragged (issue 13, defect 6). A thin part with free space on both sides (a spoon's
handle) is no wall and keeps its score. For the same reason the skeleton points are those of the
silhouette with its openings filled: a ring's skeleton runs along its wall, where every pose is
such a pinch; the filled ring's is its centre, where the fingers close across the whole cup.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from services.core.gripper import GRIPPER, Gripper2F85
from services.refine.quality import FEATURE_NAMES, LEFT, RIGHT, QualityBatch, evaluate_batch

from .geometry import planar
from .params import DEFAULT_PARAMS, SKELETON_DIRECTION_RADIUS_PX, RefinementParams
from .silhouette import Silhouette, skeleton_points


@dataclass(frozen=True)
class QualityReport:
    """The chapter-3 quality of one pose on a silhouette."""

    score: float
    collision: bool
    missing: bool
    features: dict[str, float]
    """D_t (ratio), R_r_deg, S_a_deg, S_f_px (eqs. 3.14-3.20); NaN when colliding or missing."""
    feature_scores: dict[str, float]
    pose_px: tuple[float, float, float]
    """(x_px, y_px, theta_rad) in the silhouette image."""


@dataclass(frozen=True)
class FinetuneResult:
    T_base_grasp: np.ndarray
    """^B T_PF."""
    pose_px: tuple[float, float, float]
    score: float
    input_score: float
    """The input pose's own score (before any change)."""
    iterations: int
    """Skeleton points visited (Algorithm 6.2's iteration count)."""
    skeleton_size: int
    reached_threshold: bool
    exceeded_iterations: bool
    """Algorithm 6.2 lines 15-17: more than 100 points visited without reaching the threshold."""


def gripper_in_pixels(pixel_m: float, gripper: Gripper2F85 = GRIPPER) -> tuple[float, float]:
    """(r, w): the open width and the finger width of the projected gripper (sec. 3.1.1)."""
    return gripper.stroke_m / pixel_m, gripper.finger_width_m / pixel_m


def evaluate(silhouette: Silhouette, poses_px: np.ndarray, gripper: Gripper2F85 = GRIPPER,
             params: RefinementParams = DEFAULT_PARAMS) -> QualityBatch:
    """The quality measure of chapter 3 for (N, 3) poses, centres clipped into the image."""
    h, w = silhouette.mask.shape
    poses = np.array(poses_px, dtype=np.float64).reshape(-1, 3)
    poses[:, 0] = np.clip(poses[:, 0], 0, w - 1)
    poses[:, 1] = np.clip(poses[:, 1], 0, h - 1)
    r_px, w_px = gripper_in_pixels(silhouette.pixel_m, gripper)
    return evaluate_batch(silhouette.mask, poses, r_px, w_px, params.quality_lines, params.quality)


def reports(silhouette: Silhouette, poses_px, gripper: Gripper2F85 = GRIPPER,
            params: RefinementParams = DEFAULT_PARAMS) -> list[QualityReport]:
    """QualityReport of each (x_px, y_px, theta) pose, from one batch evaluation."""
    q = evaluate(silhouette, poses_px, gripper, params)
    return [
        QualityReport(
            score=float(q.score[k]),
            collision=bool(q.collision[k]),
            missing=bool(q.missing[k]),
            features=dict(zip(FEATURE_NAMES, map(float, q.features[k]))),
            feature_scores=dict(zip(FEATURE_NAMES, map(float, q.feature_scores[k]))),
            pose_px=tuple(map(float, q.poses[k])),
        )
        for k in range(len(q))
    ]


def pose_in_plane(silhouette: Silhouette, T_base_grasp: np.ndarray) -> np.ndarray | None:
    """(x_px, y_px, theta) of a pose carried onto the silhouette's plane: its origin and closing
    direction projected along the plane's z; None if it lies outside the image or its closing
    direction is along the plane's z."""
    T_rel = np.linalg.solve(silhouette.T_base_plane, T_base_grasp)
    x_axis = T_rel[:2, 0]
    if np.hypot(*x_axis) < 0.5:  # closing direction more than 60 deg out of the plane
        return None
    xy = silhouette.to_px(T_rel[:2, 3])
    h, w = silhouette.mask.shape
    if not (0 <= xy[0] <= w - 1 and 0 <= xy[1] <= h - 1):
        return None
    return np.array([xy[0], xy[1], np.arctan2(x_axis[1], x_axis[0])])


def opening(silhouette: Silhouette) -> np.ndarray:
    """(H, W) bool: the silhouette's holes, background enclosed by the object (a cup's inside)."""
    mask = np.asarray(silhouette.mask, bool)
    return ndimage.binary_fill_holes(mask) & ~mask


def wall_pinches(silhouette: Silhouette, q: QualityBatch, opening_px: np.ndarray,
                 gripper: Gripper2F85 = GRIPPER) -> np.ndarray:
    """(N,) bool: the pose closes on a wall thinner than ``gripper.min_pinched_wall_m`` (the closed
    width between the two fingers' outermost grasp points) with a finger, just outside its grasp
    point on the closing line, inside ``opening_px`` (the silhouette's holes, :func:`opening`)."""
    gd = q.grasp_distance_px   # fmin / fmax skip NaN (lines without a grasp point); all NaN: NaN
    left, right = np.fmin.reduce(gd[:, LEFT], axis=1), np.fmax.reduce(gd[:, RIGHT], axis=1)
    with np.errstate(invalid="ignore"):
        thin = (right - left) * silhouette.pixel_m < gripper.min_pinched_wall_m   # False where NaN
    half_finger_px = gripper.finger_thickness_m / silhouette.pixel_m / 2
    h, w = opening_px.shape
    c, s = np.cos(q.poses[:, 2]), np.sin(q.poses[:, 2])
    inside = np.zeros(len(q), bool)
    for x in (left - half_finger_px, right + half_finger_px):   # each finger's middle, on the centre line
        u = np.rint(q.poses[:, 0] + np.nan_to_num(x) * c).astype(np.intp)
        v = np.rint(q.poses[:, 1] + np.nan_to_num(x) * s).astype(np.intp)
        ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        inside[ok] |= opening_px[v[ok], u[ok]]
    return thin & inside


def scores(silhouette: Silhouette, q: QualityBatch, opening_px: np.ndarray, gripper: Gripper2F85) -> np.ndarray:
    """(N,) the chapter-3 score of each pose, 0 for a wall pinch (:func:`wall_pinches`)."""
    return np.where(wall_pinches(silhouette, q, opening_px, gripper), 0.0, q.score)


def _best_near(silhouette: Silhouette, seeds_px: np.ndarray, gripper: Gripper2F85,
               params: RefinementParams, opening_px: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per seed pose, the best pose met while moving it by its translation and rotation
    predictors, its score (:func:`scores`), and the seed's own score."""
    poses = np.array(seeds_px, dtype=np.float64)
    best, best_score = poses.copy(), np.full(len(poses), -1.0)
    for round_ in range(params.near_point_rounds + 1):
        q = evaluate(silhouette, poses, gripper, params)
        score = scores(silhouette, q, opening_px, gripper)
        if round_ == 0:
            seed_score = score.copy()
        better = score > best_score
        best[better], best_score[better] = q.poses[better], score[better]
        if round_ == params.near_point_rounds:
            break
        scored = ~q.collision & ~q.missing
        theta = q.poses[:, 2]
        shift = np.where(scored, q.translation_px, 0.0)
        turn = np.where(scored, q.rotation_direction * np.radians(q.features[:, 1]), 0.0)
        poses = q.poses + np.column_stack([shift * np.cos(theta), shift * np.sin(theta), turn])
    return best, best_score, seed_score


def _across_skeleton(points_px: np.ndarray, at: np.ndarray) -> np.ndarray:
    """(len(at),) roll across the skeleton at each of ``at``: normal to the principal direction of
    the skeleton points within SKELETON_DIRECTION_RADIUS_PX."""
    pairs = cKDTree(at).sparse_distance_matrix(cKDTree(points_px), SKELETON_DIRECTION_RADIUS_PX,
                                               output_type="ndarray")
    i, j = pairs["i"], pairs["j"]
    d = points_px[j] - at[i]
    n = len(at)
    sxx = np.bincount(i, d[:, 0] ** 2, n)
    syy = np.bincount(i, d[:, 1] ** 2, n)
    sxy = np.bincount(i, d[:, 0] * d[:, 1], n)
    return 0.5 * np.arctan2(2 * sxy, sxx - syy) + np.pi / 2


def _wrap_half_turn(theta_rad: float) -> float:
    """The same parallel-jaw grasp with the smaller roll: theta in (-pi/2, pi/2]."""
    return float(theta_rad - np.pi * np.ceil((theta_rad - np.pi / 2) / np.pi))


def finetune(silhouette: Silhouette, gripper: Gripper2F85 = GRIPPER,
             params: RefinementParams = DEFAULT_PARAMS) -> FinetuneResult:
    """Algorithm 6.2 on the silhouette of the pose ``silhouette.T_base_plane``."""
    threshold, chunks = params.score_threshold, params.skeleton_chunks
    centre = silhouette.centre_px
    start = np.array([[centre[0], centre[1], 0.0]])  # the input pose
    opening_px = opening(silhouette)
    input_score = float(scores(silhouette, evaluate(silhouette, start, gripper, params), opening_px, gripper)[0])
    if input_score > threshold:  # Fig. 6.12: only a pose below the threshold is adjusted
        return FinetuneResult(silhouette.T_base_plane.copy(), (float(centre[0]), float(centre[1]), 0.0),
                              input_score, input_score, 0, 0, True, False)

    skeleton = skeleton_points(replace(silhouette, mask=silhouette.mask | opening_px))
    skeleton = skeleton[np.argsort(np.hypot(*(skeleton - centre).T), kind="stable")]  # line 1

    def skeleton_seeds(points):  # two rolls per point: the pose's own and across the skeleton
        rolls = np.column_stack([np.zeros(len(points)), _across_skeleton(skeleton, points)])
        return np.column_stack([np.repeat(points, 2, axis=0), rolls.ravel()])

    def per_point(poses, score):  # the better of each point's two rolls
        pick = np.argmax(score.reshape(-1, 2), axis=1)
        at = np.arange(len(pick))
        return poses.reshape(-1, 2, 3)[at, pick], score.reshape(-1, 2)[at, pick]

    # The input pose's own near-point search and the first batch of skeleton points together.
    first = skeleton[:chunks[0]]
    poses, found, _ = _best_near(silhouette, np.vstack([start, skeleton_seeds(first)]), gripper, params, opening_px)
    best_pose, best_score = poses[0], float(found[0])
    batches = [per_point(poses[1:], found[1:])]

    iteration, reached, exceeded = 0, best_score > threshold, False
    for b, end in enumerate(chunks):
        if reached or exceeded:
            break
        if b > 0:
            points = skeleton[chunks[b - 1]:end]
            if len(points) == 0:
                break
            batches.append(per_point(*_best_near(silhouette, skeleton_seeds(points), gripper, params, opening_px)[:2]))
        for pose, score in zip(*batches[b]):  # lines 5-19
            iteration += 1
            if score > best_score:
                best_pose, best_score = pose, float(score)
            if score > threshold:
                reached = True
                break
            if iteration > params.max_skeleton_iterations:
                exceeded = True
                break

    x, y = silhouette.to_G(best_pose[:2])
    theta = _wrap_half_turn(best_pose[2])
    T = silhouette.T_base_plane @ planar(x, y, theta)
    return FinetuneResult(T, (float(best_pose[0]), float(best_pose[1]), theta), best_score, input_score,
                          iteration, len(skeleton), reached, exceeded)

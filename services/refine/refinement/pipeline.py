"""The grasp pose refinement of dissertation chapter 6 as one call.

    ^I T_R = ^I T_DR  ^DR T_PC  ^PC T_DP  ^DP T_PF        (eq. 6.2)

direction (6.1) -> coarse projection adjustment (6.2) -> depth (6.3) -> silhouette (6.4.1) ->
quality finetuning (6.4.2, Algorithm 6.2) -> the final cloud-based x / y / roll tuning (6.4.2).

Which cloud each step reads: the object cloud for every surface, contact and silhouette; the scene
(the object's own points in it excluded) for the gripper's collision boxes (the y change); object and
scene together for what a fingertip could hit beside the object (depth ROI-2/3). The table itself is
the fitted support plane, not its noisy points (``support.py``).

The final tuning is a safety check against a noisy silhouette; it is kept when it does not lower the
quality score or when it leaves fewer points in the collision boxes [choice], so refinement never
trades score for nothing (``RefinementResult.final_tuning_kept`` says which).

Without object data that can carry it (too few points, no surface around the grasp) the initial
grasp is returned unrefined, and ``RefinementResult.kept_initial`` says why [choice]: each stage
keeps its parameters when it finds nothing (sec. 6.1.2 does so for the pitch), but the stages after
it still moved a detector's grasp that held by 6 cm onto nothing (issue 13, defect 5).
"""
from __future__ import annotations

import time
from contextlib import contextmanager

import numpy as np
from scipy.spatial import cKDTree

from services.core.arm import PREGRASP_DISTANCE_M
from services.core.collision import count_points_in_boxes, gripper_boxes
from services.core.gripper import GRIPPER, Gripper2F85
from services.core.support import SupportPlane

from .coarse import CoarseResult, adjust
from .depth import refine_depth
from .direction import refine_direction
from .finetune import FinetuneResult, QualityReport, finetune, pose_in_plane, reports
from .geometry import to_frame
from .inputs import RefinementInputError, check_camera_mask, check_points, validate
from .params import DEFAULT_PARAMS, MIN_OBJECT_POINTS, OBJECT_EXCLUSION_RADIUS_M, RefinementParams
from .result import STAGES, KeptInitial, RefinementResult, RefinementWarning
from .silhouette import CameraMask, Silhouette, from_cloud, from_mask, silhouette_roi
from .support import below_support_m, given_support_problem, hidden_object_points, object_support, off_support

W = RefinementWarning


def refine_grasp(T_base_grasp: np.ndarray | None, object_points_base: np.ndarray,
                 scene_points_base: np.ndarray | None = None, silhouette: CameraMask | None = None, *,
                 gripper: Gripper2F85 = GRIPPER, params: RefinementParams = DEFAULT_PARAMS,
                 approach_sweep_m: float = PREGRASP_DISTANCE_M, support: SupportPlane | None = None) -> RefinementResult:
    """Refine a grasp (dissertation chapter 6).

    T_base_grasp: (4, 4) initial T_base_gripper (G: z approach, x closing, y along the finger width),
        or None for :func:`default_top_down_grasp` (path b1 of Fig. 7.1).
    object_points_base: (N, 3) the object's fused cloud in the base frame, metres (N >= 10 finite).
    scene_points_base: (M, 3) the scene (table, neighbours; may include the object), or None.
    silhouette: a segmentation mask with its camera model, used instead of the cloud silhouette
        (Algorithm 6.1) for the quality finetuning, as for thin objects in path b1.
    params: the tunable thresholds (the refine service's ``[refinement]`` settings).
    approach_sweep_m: the straight last stretch of the approach (the arm's pre-grasp distance, 0.1 m
        in diss. 7.2; the refine service passes its ``arm`` setting's). The collision count and the
        back-off to a clear stage include the space the boxes sweep along it, as the detector's
        check does, so that both agree on what a collision is; 0 checks the boxes at the pose only.
    support: the plane the object stands on, in B, when the caller knows it (the vision service fits
        it on the first view while the arm moves on); None: fitted here to the scene (``support.py``).
        A plane tilted more than the own fit allows, or one the object's points do not stand on, is
        refused (RefinementInputError).

    Raises :class:`RefinementInputError` (a ValueError, with ``.field``) on bad input. A pose the
    object data cannot refine (no object near it, too few points, no surface around it) comes back
    unchanged, ``kept_initial`` naming why (:class:`KeptInitial`).
    """
    timings: dict[str, float] = {}
    start = time.perf_counter()

    @contextmanager
    def timed(stage: str):
        t = time.perf_counter()
        yield
        timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - t

    with timed("validate"):
        if not (isinstance(approach_sweep_m, (int, float)) and np.isfinite(approach_sweep_m) and approach_sweep_m >= 0):
            raise RefinementInputError("approach_sweep_m", f"must be a finite length >= 0, got {approach_sweep_m!r}")
        inputs = validate(T_base_grasp, object_points_base, scene_points_base, silhouette)
        obj, scene, mask = inputs.object_points_base, inputs.scene_points_base, inputs.silhouette
    with timed("support"):
        scene = _obstacles(scene, obj)           # without the object's own points
        if support is None:
            support = object_support(scene, obj)
        elif (problem := given_support_problem(obj, support)) is not None:
            raise RefinementInputError("support", problem)
        # The cameras look down: what stands on the support is solid down to it (the detector's
        # height map assumes the same). Without its unseen sides, an object right under the view
        # poses is only its top face, and a finger is refined through its side (issue 13, defect 8).
        sides = hidden_object_points(obj, support)
    with timed("validate"):
        T0 = inputs.T_base_grasp
        if T0 is None:
            T0 = _top_down(obj, mask, gripper)
        n_seen = len(obj)                       # the data the cameras gave, before the filled-in sides
        obj = np.concatenate([obj, sides])
        warnings = [W.NON_FINITE_POINTS] if inputs.dropped_non_finite else []
        contact_centre = T0[:3, :3] @ (0.0, 0.0, gripper.contact_center_z_m) + T0[:3, 3]
        far = np.linalg.norm(obj - contact_centre, axis=1).min() > params.max_grasp_to_object_m

    if far:
        timings["total"] = time.perf_counter() - start
        poses = {stage: T0 for stage in STAGES}
        return RefinementResult(T0, poses, None, None, (*warnings, W.FAR_FROM_OBJECT), timings, 0, False,
                                kept_initial=KeptInitial.FAR_FROM_OBJECT)

    with timed("obstacles"):
        obstacles = off_support(scene, support)   # the plane stands for the table
        colliders = np.concatenate([obj, obstacles])

    with timed("quality_before"):
        sil_before = _silhouette(T0, obj, mask, gripper)
        q_before = reports(sil_before, [*sil_before.centre_px, 0.0], gripper, params)[0] if sil_before else None

    def kept(reason: KeptInitial, **stages) -> RefinementResult:
        n = collision_points(T0, colliders, gripper, approach_sweep_m)
        collides = n > 0 or below_support_m(T0, support, gripper) > params.support_tolerance_m
        timings["total"] = time.perf_counter() - start
        return RefinementResult(T0, {stage: T0 for stage in STAGES}, q_before, q_before,
                                (*warnings, *([W.COLLISION] if collides else [])), timings, n, False,
                                silhouette_before=sil_before, kept_initial=reason, **stages)

    if n_seen < params.min_refinable_points:
        return kept(KeptInitial.TOO_FEW_OBJECT_POINTS)

    with timed("direction"):
        direction = refine_direction(T0, obj, gripper)
    if direction.no_surface_data:
        warnings.append(W.NO_SURFACE_DATA)
        return kept(KeptInitial.NO_SURFACE_DATA, direction=direction)

    with timed("coarse"):
        coarse = adjust(direction.T_base_grasp, obj, obstacles, gripper)
    if coarse.no_grasp_region_points:
        warnings.append(W.NO_GRASP_REGION_POINTS)

    with timed("depth"):
        depth = refine_depth(coarse.T_base_grasp, obj, obstacles, gripper, params, support)
    if depth.no_depth_data:
        warnings.append(W.NO_DEPTH_DATA)
    elif depth.shallow:
        warnings.append(W.SHALLOW_GRASP)
    elif depth.limited:
        warnings.append(W.DEPTH_LIMITED)
    T_depth = depth.T_base_grasp

    with timed("silhouette"):
        sil = _silhouette(T_depth, obj, mask, gripper)
    fine: FinetuneResult | None = None
    T_fine = T_depth
    if sil is None:
        warnings.append(W.NO_SILHOUETTE)
    else:
        with timed("finetune"):
            fine = finetune(sil, gripper, params)
            T_fine = fine.T_base_grasp
        if not fine.reached_threshold:
            warnings.append(W.LOW_QUALITY)

    with timed("final_tuning"):
        final: CoarseResult = adjust(T_fine, obj, obstacles, gripper)
        T_final, q_after, kept = final.T_base_grasp, None, True
        n_collide = collision_points(T_final, colliders, gripper, approach_sweep_m)
        if sil is not None:
            q_after, q_fine = _plane_reports(sil, [T_final, T_fine], gripper, params)
            if fine is not None and q_after is not None and q_fine is not None and q_after.score < q_fine.score - 1e-9:
                n_fine = collision_points(T_fine, colliders, gripper, approach_sweep_m)
                if n_collide >= n_fine:  # lower score, no collision removed: keep the finetuned pose
                    T_final, q_after, n_collide, kept = T_fine, q_fine, n_fine, False
        poses = dict(zip(STAGES, (T0, direction.T_base_grasp, coarse.T_base_grasp, T_depth, T_fine, T_final)))

        def clear(T: np.ndarray) -> bool:
            return collision_points(T, colliders, gripper, approach_sweep_m) == 0 and \
                below_support_m(T, support, gripper) <= params.support_tolerance_m

        if not clear(T_final):
            # [choice] A refined pose in collision is worth less than an earlier one without: the
            # latest stage pose that is clear is returned instead (finetuning and the final tuning
            # move in the grasp plane and know nothing of the table).
            backed = next((poses[stage] for stage in ("finetune", "depth", "coarse", "direction", "initial")
                           if clear(poses[stage])), None)
            if backed is not None:
                T_final, kept = backed, False
                n_collide = 0
                q_after = _plane_reports(sil, [T_final], gripper, params)[0] if sil is not None else None
                warnings.append(W.BACKED_OFF)
                poses["final"] = T_final
    if n_collide or below_support_m(T_final, support, gripper) > params.support_tolerance_m:
        warnings.append(W.COLLISION)

    timings["total"] = time.perf_counter() - start
    return RefinementResult(T_final, poses, q_before, q_after, tuple(warnings), timings, n_collide, kept,
                            direction, coarse, depth, fine, final, sil, sil_before)


def default_top_down_grasp(object_points_base: np.ndarray, *, silhouette: CameraMask | None = None,
                           gripper: Gripper2F85 = GRIPPER) -> np.ndarray:
    """The universal default grasp of path b1 (Fig. 7.1; sec. 8.3.1 step 7): straight down over the
    object, closing across its narrow side, the fingertips d_gd below its top.

    [choice] Centre and narrow side come from the object's footprint: the segmentation mask carried
    onto the horizontal plane at the object's top when a mask is given, else the cloud's x-y; the
    narrow side is the footprint's minor principal axis. The refinement then sets depth and the
    projection parameters. Raises RefinementInputError on a bad cloud or mask."""
    obj, _ = check_points("object_points_base", object_points_base, MIN_OBJECT_POINTS)
    mask = None if silhouette is None else check_camera_mask(silhouette)
    return _top_down(obj, mask, gripper)


def collision_points(T_base_grasp: np.ndarray, points_base: np.ndarray, gripper: Gripper2F85 = GRIPPER,
                     sweep_m: float = 0.0) -> int:
    """Points inside the pose's finger (open), housing and forearm boxes (the boxes of Fig. 7.3),
    swept back ``sweep_m`` along the approach."""
    boxes = gripper_boxes(gripper=gripper, sweep_m=sweep_m)
    return int(count_points_in_boxes(T_base_grasp, points_base, boxes)[0])


def _top_down(obj: np.ndarray, mask: CameraMask | None, gripper: Gripper2F85) -> np.ndarray:
    top = float(obj[:, 2].max())
    footprint = obj[:, :2] if mask is None else _mask_on_plane(mask, top)
    if len(footprint) < 3:
        footprint = obj[:, :2]
    centre = footprint.mean(axis=0)
    _, vectors = np.linalg.eigh(np.cov((footprint - centre).T))
    x_axis = vectors[:, 0] if vectors[0, 0] >= 0 else -vectors[:, 0]  # minor axis, a fixed sign
    x_G = np.array([x_axis[0], x_axis[1], 0.0])
    z_G = np.array([0.0, 0.0, -1.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x_G, np.cross(z_G, x_G), z_G])
    T[:3, 3] = (centre[0], centre[1], top - gripper.desired_grasp_depth_m + gripper.fingertip_z_m)
    return T


def _mask_on_plane(mask: CameraMask, z_m: float) -> np.ndarray:
    """(K, 2) base x-y where the rays through the mask's object pixels meet the plane z = z_m."""
    rows, cols = np.nonzero(mask.mask)
    step = max(1, len(rows) // 4000)  # a few thousand rays describe a footprint
    pixels = np.column_stack([cols[::step], rows[::step], np.ones(len(rows[::step]))])
    rays = pixels @ np.linalg.inv(mask.K).T @ mask.T_base_cam[:3, :3].T
    origin = mask.T_base_cam[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (z_m - origin[2]) / rays[:, 2]
    hit = np.isfinite(t) & (t > 0)
    return origin[:2] + t[hit, None] * rays[hit, :2]


def _obstacles(scene: np.ndarray, obj: np.ndarray) -> np.ndarray:
    """The scene without the object's own points (those within OBJECT_EXCLUSION_RADIUS_M of it)."""
    if len(scene) == 0:
        return scene
    r = OBJECT_EXCLUSION_RADIUS_M
    near = np.all((scene >= obj.min(axis=0) - r) & (scene <= obj.max(axis=0) + r), axis=1)
    is_object = np.zeros(len(scene), bool)
    if near.any():
        distance, _ = cKDTree(obj).query(scene[near], distance_upper_bound=r)
        is_object[near] = np.isfinite(distance)
    return scene[~is_object]


def _silhouette(T: np.ndarray, obj: np.ndarray, mask: CameraMask | None, gripper: Gripper2F85) -> Silhouette | None:
    if mask is None:
        return from_cloud(T, obj, gripper)
    # The mask lies on the object: carry it onto the plane through the object's part in V_sroi.
    P = to_frame(T, obj)
    P = P[silhouette_roi(gripper).contains(P)]
    plane_z = float(np.median(P[:, 2])) if len(P) else gripper.contact_center_z_m
    return from_mask(T, mask, plane_z)


def _plane_reports(sil: Silhouette, poses: list[np.ndarray], gripper: Gripper2F85,
                   params: RefinementParams) -> list[QualityReport | None]:
    """Quality of each pose carried onto the silhouette's plane, in one evaluation; None for a
    pose that does not land in the image."""
    in_plane = [pose_in_plane(sil, T) for T in poses]
    found = [p for p in in_plane if p is not None]
    scored = iter(reports(sil, np.stack(found), gripper, params) if found else [])
    return [None if p is None else next(scored) for p in in_plane]

"""The 6-DoF pose of a known object from a burst of RGB-D frames (dissertation sec. 4.3, Fig. 4.6).

Per frame:
  1. crop the depth image to the object's mask and/or bounding box from the segmentation and
     deproject only that crop ("crop the scene depth image to the object region", sec. 4.3; the
     mask is the tighter crop of the same segmentation result and keeps the table out);
  2. estimate the crop's normals (open3d), turned towards the camera;
  3. downsample model and crop to a fixed number of points by farthest-point sampling (the first
     tweak of sec. 4.3: few enough that matching takes under 0.1 s, enough to keep the geometry;
     unlike voxel averaging it keeps each point's own normal, so the two sides of a thin wall do not
     average to nothing);
  4. point-pair-feature matching (``cv2.ppf_match_3d.PPF3DDetector``, Drost et al. [31]) gives
     pose hypotheses with their Hough votes;
  5. each of the :data:`HYPOTHESES_PER_FRAME` most-voted is refined by a short, coarse ICP and
     scored by how well it explains the frame (:meth:`KnownObjectLocator.score`); the frame's
     result is the best-scoring one, with its PPF votes.

Over the burst (the second tweak of sec. 4.3: "the same method described in Section 4.1", by which
the text means the result voting of 4.2, with the matcher's own votes in place of base votes times
confidence): each frame's result carries its
PPF votes; results that are the same pose add up their votes, and the most-voted pose wins.
"The same pose" means the two poses put the model's surface in the same place: the mean distance
from the points of one posed model to the surface of the other (ADD-S) is under
:data:`SAME_POSE_REL` of the diameter. So a box turned by 180 deg, which looks identical, counts as
the same result instead of splitting the votes.

Then the winner is refined against the crops of all frames that agreed with it, merged in one
frame (which averages the depth noise):
  6. look-alike turns: PPF's votes barely tell apart the turns of a nearly symmetric body (a mug
     about its axis: only the handle differs, a few percent of the points), and ICP only finds the
     right one from within about 10 deg (measured on a mug: 16 wall facets make local minima). At
     construction the model's *look-alike turns* are found: turns by multiples of
     :data:`SYMMETRY_STEP_DEG` about the model's near-symmetry axes (its own and principal axes,
     each placed by registering the model onto its half-turned copy) that move its surface by
     less than :data:`LOOK_ALIKE_REL` of the diameter on average, yet are no exact symmetry (those
     change nothing and are skipped). The winner is scored in each of them, the best
     :data:`LOOK_ALIKE_REFINED` are refined by a coarse ICP, and the best-scoring is kept;
  7. ICP (open3d, point-to-plane, coarse then at :data:`INLIER_DISTANCE_M`).

For the GUI (sec. 4.3: "when false matching occurs, the human user can identify the error"):
``fitness`` (fraction of the crop within INLIER_DISTANCE_M of the posed model), ``inlier_rmse_m``,
``see_through`` (fraction of the model's camera-facing points behind which the camera measured
something farther away: it saw through where the model claims a surface) and the vote share;
``accepted`` is the suggestion, with the reason when it is False. A view that cannot tell
look-alikes apart (a mug whose handle is hidden behind it) gives one of them, fitting as well as
the truth: the GUI's overlay of the model shows which.

Frames: the crop and the poses are in the camera optical frame C of each frame; when the frames
carry ``T_base_cam`` the burst is voted and merged in the base frame B and the result has
``T_base_obj``; without it the camera is taken as still during the burst and the result is in the
first frame's C.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Sequence

import cv2
import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from services.core.frames import RGBD
from services.vision.known.model import KnownObjectError, ObjectModel

# --- matching (sec. 4.3, first tweak) ---------------------------------------------------------------
PPF_MODEL_POINTS = 300
"""[choice] Model points the detector is trained on. DESIGN.md: "train on a few hundred model points:
training time grows fast". Measured here (one core): 0.15 to 0.4 s for 300 points (1.7 s for a
ball, whose features all look alike); 1290 voxel-sampled points of a mug took 19 s."""

PPF_SCENE_POINTS = 200
"""[choice] Crop points matched per frame (every :data:`PPF_SCENE_REF_STEP`-th a reference point).
Measured (bench/vision_known.py, one core of a shared 2-core machine): median 15 to 21 ms, p95 52
to 74 ms per frame, inside the 0.1 s rule of sec. 4.3; 300 points with every 2nd a reference took
up to 0.5 s and found no better poses on the simulated objects."""

PPF_SCENE_REF_STEP = 5
"""Every 5th crop point is a reference point: OpenCV's documented example value (1/5)."""

PPF_DISTANCE_STEP_REL = 0.05
"""Quantization of the point-pair distance relative to the model diameter: OpenCV's default, about
the spacing of 300 farthest-point samples, so a finer step only splits equal pairs."""

PPF_ANGLE_BINS = 30
"""Quantization of the point-pair angles (12 deg): OpenCV's default and Drost et al.'s value."""

PPF_GRID_REL = 0.025
"""OpenCV re-samples model and scene on a grid of 1/this cells per axis before matching. Our clouds
are already farthest-point sampled, so the grid is finer than their spacing (2.5 % of the extent,
against about 5 % for the samples) and merges nothing; a still finer grid costs a cube of cells
(at 0.005: 8 million, 0.2 s per call)."""

HYPOTHESES_PER_FRAME = 5
"""[choice] PPF poses per frame that are refined and scored: the most-voted is often a look-alike
(a bottle upside down, whose body matches as well; a box slid along itself where the image cuts
it), while a better one is among the next few."""

# --- refinement and scoring -------------------------------------------------------------------------
ICP_VOXEL_REL = 1 / 80
"""[choice] Voxel of crop and model in the final ICP, relative to the diameter: 2 mm on a 17 cm mug,
about the D435's depth noise at 0.5 m; finer only adds time."""

COARSE_VOXEL_REL = 1 / 40
"""[choice] Voxel of crop and model while scoring hypotheses and look-alike turns: twice the final
one, so a frame's short ICPs cost about what its matching does."""

NORMAL_RADIUS_REL = 0.05
"""[choice] Radius of the crop's normal estimation relative to the diameter: the PPF point spacing,
so each normal sees the surface the feature is built on (8.5 mm on a 17 cm mug)."""

NORMAL_MAX_NEIGHBOURS = 30
"""Neighbours in the normal estimation at most (open3d's hybrid search; its tutorial's value)."""

ICP_COARSE_DISTANCE_REL = PPF_DISTANCE_STEP_REL
"""Correspondence distance of the first ICP stage: one PPF distance step, the error PPF leaves."""

INLIER_DISTANCE_M = 0.004
"""[choice] A crop point within 4 mm of the posed model is explained (fitness) and takes part in the
last ICP stage: about 3 sigma of the D435 depth noise at 0.6 m (1.5 mm by the camera model of
services/sim/camera.py) plus the model's own 1 to 2 mm sampling."""

ICP_ITERATIONS = 30
"""open3d's default iteration cap; the stages converge in fewer."""

SAME_POSE_REL = 0.1
"""Two poses are the same result when their ADD-S distance is under 10 % of the model diameter: the
usual threshold for a correct pose (Hinterstoisser et al. 2012; the BOP benchmark)."""

SURFACE_POINTS = 200
"""Model points whose distances compare two poses (ADD-S): the PPF model points, thinned."""

SYMMETRY_STEP_DEG = 10.0
"""[choice] Step of the look-alike turns tried about each axis. ICP brought a mug back to its pose
from turns of -5 to +15 deg about its axis, not from -10 or +20 (facet minima): a 10 deg step leaves
at most 5 deg to ICP."""

LOOK_ALIKE_REL = 0.025
"""[choice] A turn is a look-alike when it moves the model's surface (ADD-S) by less than 2.5 % of the
diameter. Measured on the simulated objects: a mug turned about its axis moves 0.7 to 1.8 %, a
bottle upside down 1.7 %, a box about its long axis up to 2 %; tipping a mug by 30 deg about any
other axis moves it 3 % or more, and the 10 % of SAME_POSE_REL would take in every small turn of a
compact object (204 for a mug)."""

LOOK_ALIKE_REFINED = 3
"""[choice] The best look-alike turns by their score before ICP (at the coarse ICP's reach) that are
refined and scored again: a turn within 5 deg of the truth scores at the top; three cover ties."""

SEE_THROUGH_MARGIN_M = 0.01
"""[choice] The camera 'sees through' a model point when it measured more than 1 cm farther at that
pixel: several times the depth noise, so noise alone never counts."""

SEE_THROUGH_MAX_INCIDENCE_DEG = 75.0
"""[choice] Only model points whose surface faces the camera within 75 deg of the line of sight are
checked: a side seen edge-on put 12 % of a correctly posed box's points beside its silhouette
(a simulated burst, the box 1 mm off), and depth on such surfaces is poor on a real sensor."""

MIN_CROP_POINTS = 50
"""A crop with fewer valid depth points than this cannot be matched (the same floor as a model)."""


@dataclass(frozen=True)
class Hypothesis:
    """One frame's result: a refined PPF pose of the object in that frame's camera frame C."""

    frame: int
    T_cam_obj: np.ndarray
    votes: int
    score: float               # fitness times (1 - see_through), on the coarse clouds


@dataclass(frozen=True)
class LocateResult:
    """A known object's pose over a burst, with what the GUI shows to accept or reject it."""

    name: str
    T_cam_obj: np.ndarray              # in the first frame's camera frame C
    T_base_obj: np.ndarray | None      # in the base frame B, when the frames have T_base_cam
    fitness: float                     # fraction of crop points within INLIER_DISTANCE_M of the model
    inlier_rmse_m: float
    see_through: float                 # fraction of camera-facing model points the camera saw through
    votes: int                         # PPF votes of the frames that agreed on this pose
    total_votes: int                   # votes of all frames' results
    frames_agreeing: int
    frames: int
    accepted: bool
    reason: str                        # why it was not accepted ("" when it was)
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def vote_share(self) -> float:
        return self.votes / self.total_votes if self.total_votes else 0.0


# --- the accept/reject suggestion for the GUI -------------------------------------------------------
@dataclass(frozen=True)
class AcceptLimits:
    """When a located pose is suggested as accepted (the GUI shows the suggestion and its reason);
    ``[locate]`` in the vision service's settings."""

    min_fitness: float = 0.9
    """[choice] At least 90 % of the crop must be explained by the posed model. Measured on simulated
    bursts with mask crops (6 cluttered scenes x 6 objects): correct poses explained 0.958 to 1.0; a
    wrong object's model mostly 0.3 to 0.8. A crop from the bounding box alone holds the table too,
    which no model explains: its fitness is lower whatever the pose, so give the mask when there is one."""
    max_rmse_m: float = 0.003
    """[choice] Inliers may stray 3 mm (RMS) at most: correct poses left 0.9 to 1.8 mm (the depth noise
    plus the model's sampling) in the same measurement."""
    max_see_through: float = 0.05
    """[choice] At most 5 % of the model's camera-facing points may have the camera see through them:
    correct poses lost at most 2.6 % (at the mask's edge) in the same measurement; a model larger than
    the object or slid along it loses more (a mug's model on a cup 12 to 36 %, a long box's on a remote
    8 to 23 %). Blind spots, for the GUI's overlay and the user: a look-alike shape (a cup's model on a
    mug whose handle it leaves out; a mug's on a cup, 1.5 %) and a model sunk into the table (a box's
    bottom part hidden under the table top, 0 %)."""
    min_mask_coverage: float = 0.6
    """[choice] The least share of the posed model's visible surface that must fall on the instance's
    mask when the instance was found by a search (services/vision/known/search.py): a large model
    fitted to a small object explains every crop point (fitness 1) with a fraction of its surface,
    the rest over the table or a neighbour."""

    def __post_init__(self) -> None:
        for name in ("min_fitness", "max_see_through", "min_mask_coverage"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be a share in [0, 1], got {getattr(self, name)}")
        if not 0.0 < self.max_rmse_m <= 0.05:
            raise ValueError(f"max_rmse_m must be in (0, 0.05] m, got {self.max_rmse_m}")


DEFAULT_ACCEPT = AcceptLimits()


class KnownObjectLocator:
    """Finds one known object's pose. Construction trains the PPF detector (keep one per object);
    ``name`` is only carried into results."""

    def __init__(self, model: ObjectModel, *, name: str = "object", accept: AcceptLimits = DEFAULT_ACCEPT):
        self.name = name
        self.accept = accept
        self.model = model
        self.diameter_m = model.diameter_m
        t0 = time.perf_counter()
        full = model.to_o3d()
        ppf_model = full.farthest_point_down_sample(min(PPF_MODEL_POINTS, len(full.points)))
        self._detector = cv2.ppf_match_3d.PPF3DDetector(PPF_GRID_REL, PPF_DISTANCE_STEP_REL, PPF_ANGLE_BINS)
        self._detector.trainModel(_ppf_array(ppf_model))
        self.train_s = time.perf_counter() - t0
        # ICP targets: the model with its own (exact) normals, thinned to the two voxels.
        self._fine_model = _thinned(full, self.diameter_m * ICP_VOXEL_REL)
        self._coarse_model = _thinned(full, self.diameter_m * COARSE_VOXEL_REL)
        self._model_tree = cKDTree(np.asarray(self._fine_model.points))
        self._coarse_tree = cKDTree(np.asarray(self._coarse_model.points))
        surface = np.asarray(ppf_model.points)
        self._surface_obj = surface[np.linspace(0, len(surface) - 1, min(SURFACE_POINTS, len(surface))).astype(int)]
        self.look_alike_turns = self._look_alike_turns()
        self.setup_s = time.perf_counter() - t0          # training plus the look-alike turns

    # --- one frame --------------------------------------------------------------------------------
    def crop(self, frame: RGBD, mask: np.ndarray | None = None,
             bbox_px: tuple[int, int, int, int] | None = None) -> o3d.geometry.PointCloud:
        """The crop's points in C with normals towards the camera, at the ICP voxel."""
        points_cam = frame.points_cam(crop_region(frame, mask, bbox_px))
        if len(points_cam) < MIN_CROP_POINTS:
            raise KnownObjectError(f"the crop has {len(points_cam)} valid depth points; at least {MIN_CROP_POINTS} "
                                   f"are needed (is the mask or box on the object, and does it have depth?)")
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_cam))
        pc = pc.voxel_down_sample(self.diameter_m * ICP_VOXEL_REL)
        if len(pc.points) < MIN_CROP_POINTS:
            raise KnownObjectError(f"the crop has {len(pc.points)} points at a {self.diameter_m * ICP_VOXEL_REL * 1e3:.1f} mm "
                                   f"voxel; at least {MIN_CROP_POINTS} are needed (is the object this small in the image?)")
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(self.diameter_m * NORMAL_RADIUS_REL,
                                                                 NORMAL_MAX_NEIGHBOURS))
        pc.orient_normals_towards_camera_location(np.zeros(3))
        return pc

    def match(self, crop_cam: o3d.geometry.PointCloud) -> list[tuple[np.ndarray, int]]:
        """PPF hypotheses (T_cam_obj, votes) for a crop, most votes first."""
        scene = crop_cam.farthest_point_down_sample(min(PPF_SCENE_POINTS, len(crop_cam.points)))
        results = self._detector.match(_ppf_array(scene), 1.0 / PPF_SCENE_REF_STEP, PPF_GRID_REL)
        results = sorted(results, key=lambda r: -r.numVotes)
        return [(np.asarray(r.pose, dtype=np.float64), int(r.numVotes)) for r in results]

    def frame_result(self, index: int, frame: RGBD, crop_cam: o3d.geometry.PointCloud) -> Hypothesis | None:
        """The best-scoring of the frame's HYPOTHESES_PER_FRAME most-voted PPF poses, refined; None if none."""
        coarse = _thinned(crop_cam, self.diameter_m * COARSE_VOXEL_REL)
        best = None
        for T_cam_obj, votes in self.match(crop_cam)[:HYPOTHESES_PER_FRAME]:
            T_cam_obj = self.refine(coarse, T_cam_obj, coarse=True)
            score = self.score(coarse, T_cam_obj, frame, np.eye(4))
            if best is None or (score, votes) > (best.score, best.votes):
                best = Hypothesis(index, T_cam_obj, votes, score)
        return best

    # --- fitting and scoring ----------------------------------------------------------------------
    def refine(self, scene: o3d.geometry.PointCloud, T_scene_obj: np.ndarray, coarse: bool = False) -> np.ndarray:
        """T_scene_obj after ICP of the scene points onto the model: one stage at a PPF distance step
        when ``coarse``, else that and a second at INLIER_DISTANCE_M on the fine model.

        The scene is the source, so each scene point seeks the model's surface (the model's far side
        never pulls at its near one) and the model's exact normals serve the point-to-plane error.
        """
        reg = o3d.pipelines.registration
        model = self._coarse_model if coarse else self._fine_model
        stages = (self.diameter_m * ICP_COARSE_DISTANCE_REL,) + (() if coarse else (INLIER_DISTANCE_M,))
        T_obj_scene = np.linalg.inv(T_scene_obj)
        for distance in stages:
            result = reg.registration_icp(scene, model, distance, T_obj_scene,
                                          reg.TransformationEstimationPointToPlane(),
                                          reg.ICPConvergenceCriteria(max_iteration=ICP_ITERATIONS))
            if result.fitness == 0:            # no correspondences: keep the last pose
                break
            T_obj_scene = result.transformation
        return np.linalg.inv(T_obj_scene)

    def fitness(self, scene: o3d.geometry.PointCloud, T_scene_obj: np.ndarray, coarse: bool = False) -> tuple[float, float]:
        """(fraction of scene points within INLIER_DISTANCE_M of the posed model, their RMS distance)."""
        model = self._coarse_model if coarse else self._fine_model
        result = o3d.pipelines.registration.evaluate_registration(scene, model, INLIER_DISTANCE_M,
                                                                   np.linalg.inv(T_scene_obj))
        return float(result.fitness), float(result.inlier_rmse)

    def score(self, scene_coarse: o3d.geometry.PointCloud, T_scene_obj: np.ndarray, frame: RGBD,
              T_scene_cam: np.ndarray, inlier_m: float = INLIER_DISTANCE_M) -> float:
        """How well a pose explains what the camera saw: fitness (crop points within ``inlier_m``)
        times (1 - see-through), on the coarse clouds. Both matter: fitness alone is 1 for a model
        slid along a box the image cuts."""
        T_obj_scene = np.linalg.inv(T_scene_obj)
        points_obj = np.asarray(scene_coarse.points) @ T_obj_scene[:3, :3].T + T_obj_scene[:3, 3]
        distance, _ = self._coarse_tree.query(points_obj, distance_upper_bound=inlier_m)
        fitness = float(np.mean(np.isfinite(distance)))
        see = self.see_through(frame, np.linalg.inv(T_scene_cam) @ T_scene_obj, coarse=True)
        return fitness * (1 - see)

    def see_through(self, frame: RGBD, T_cam_obj: np.ndarray, coarse: bool = False) -> float:
        """Fraction of the posed model's camera-facing points (with a depth reading at their pixel)
        behind which the camera measured more than SEE_THROUGH_MARGIN_M farther."""
        u, v, z_model = self._facing_pixels(frame, T_cam_obj, coarse)
        measured = frame.depth_m[v, u]
        counted = measured > 0
        if not counted.any():
            return 0.0
        return float(np.mean(measured[counted] > z_model[counted] + SEE_THROUGH_MARGIN_M))

    def mask_coverage(self, frame: RGBD, T_cam_obj: np.ndarray, mask: np.ndarray) -> float:
        """Fraction of the posed model's camera-facing, unoccluded points (nothing measured more than
        SEE_THROUGH_MARGIN_M in front of them) whose pixel lies in ``mask``: low when the model is
        larger than the crop it was matched to, and fits only a part of it to another object."""
        u, v, z_model = self._facing_pixels(frame, T_cam_obj, coarse=True)
        measured = frame.depth_m[v, u]
        unoccluded = (measured == 0) | (measured > z_model - SEE_THROUGH_MARGIN_M)
        if not unoccluded.any():
            return 0.0
        return float(np.mean(mask[v[unoccluded], u[unoccluded]]))

    def _facing_pixels(self, frame: RGBD, T_cam_obj: np.ndarray, coarse: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, v, z) of the posed model's points that face the camera and project into the image."""
        model = self._coarse_model if coarse else self._fine_model
        R, t = T_cam_obj[:3, :3], T_cam_obj[:3, 3]
        p = np.asarray(model.points) @ R.T + t
        n = np.asarray(model.normals) @ R.T
        # Facing the camera at the origin of C, and not at a grazing angle: there the tiniest pose
        # error moves a point off the silhouette, and the sensor reads poorly anyway.
        facing = -np.einsum("ij,ij->i", p, n) > np.cos(np.radians(SEE_THROUGH_MAX_INCIDENCE_DEG)) * np.linalg.norm(p, axis=1)
        p = p[facing & (p[:, 2] > 0)]
        k = frame.intrinsics
        u = np.round(p[:, 0] * k.fx_px / p[:, 2] + k.cx_px).astype(int)
        v = np.round(p[:, 1] * k.fy_px / p[:, 2] + k.cy_px).astype(int)
        h, w = frame.shape
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        return u[inside], v[inside], p[inside, 2]

    def surface_distance(self, T_a: np.ndarray, T_b: np.ndarray) -> float:
        """ADD-S: mean distance from the model's surface points posed by T_a to the model posed by T_b."""
        T = np.linalg.inv(T_b) @ T_a                   # pose a seen from the object frame of pose b
        return float(self._model_tree.query(self._surface_obj @ T[:3, :3].T + T[:3, 3])[0].mean())

    # --- the burst --------------------------------------------------------------------------------
    def locate(self, frames: Sequence[RGBD], mask: np.ndarray | Sequence[np.ndarray] | None = None,
               bbox_px: tuple[int, int, int, int] | None = None) -> LocateResult:
        """The object's pose over a burst (sec. 4.3). ``mask``: one (H, W) mask for all frames (the
        burst's voted mask) or one per frame; ``bbox_px``: (u_min, v_min, u_max, v_max), columns and
        rows, max exclusive. At least one of the two."""
        frames = list(frames)
        if not frames:
            raise KnownObjectError("locate needs at least one frame")
        masks = _per_frame(mask, len(frames))
        has_pose = [f.T_base_cam is not None for f in frames]
        if any(has_pose) and not all(has_pose):
            raise KnownObjectError("either every frame of the burst has T_base_cam or none has")
        in_base = all(has_pose)
        # T_ref_cam per frame: B when known, else the first camera (held still during a burst).
        T_ref_cam = [np.asarray(f.T_base_cam, dtype=np.float64) if in_base else np.eye(4) for f in frames]

        timings = {"crop_s": 0.0, "match_and_score_s": 0.0}
        crops, results = [], []
        for i, (frame, m) in enumerate(zip(frames, masks)):
            t0 = time.perf_counter()
            crops.append(self.crop(frame, m, bbox_px))
            t1 = time.perf_counter()
            hyp = self.frame_result(i, frame, crops[-1])
            timings["crop_s"] += t1 - t0
            timings["match_and_score_s"] += time.perf_counter() - t1
            if hyp is not None:
                results.append(hyp)
        if not results:
            raise KnownObjectError(f"no pose of {self.name!r} was found in any of the {len(frames)} frames")

        # Burst voting: same poses (ADD-S below SAME_POSE_REL of the diameter) add their votes.
        t0 = time.perf_counter()
        T_ref_obj = [T_ref_cam[h.frame] @ h.T_cam_obj for h in results]
        winner = max(self._group(T_ref_obj, results), key=lambda g: sum(results[i].votes for i in g))
        best = max(winner, key=lambda i: (results[i].score, results[i].votes))

        # The agreeing frames' crops, merged in the reference frame; the look-alike turns; final ICP.
        merged = o3d.geometry.PointCloud()
        for f in sorted({results[i].frame for i in winner}):
            merged += o3d.geometry.PointCloud(crops[f]).transform(T_ref_cam[f])
        merged = _thinned(merged, self.diameter_m * ICP_VOXEL_REL)
        merged_coarse = _thinned(merged, self.diameter_m * COARSE_VOXEL_REL)
        turned = [T_ref_obj[best] @ S for S in self.look_alike_turns]
        # Before ICP a turn is only as close as the turn step: score it with the coarse ICP's reach,
        # or a turn that lines up a mug's wall facets would beat the one that finds its handle.
        reach = self.diameter_m * ICP_COARSE_DISTANCE_REL
        first = [self.score(merged_coarse, T, frames[0], T_ref_cam[0], reach) for T in turned]
        candidates = [T_ref_obj[best]] + [self.refine(merged_coarse, turned[i], coarse=True)
                                          for i in np.argsort(first)[::-1][:LOOK_ALIKE_REFINED]]
        scores = [self.score(merged_coarse, T, frames[0], T_ref_cam[0]) for T in candidates]
        T_ref_obj_final = self.refine(merged, candidates[int(np.argmax(scores))])
        fitness, rmse = self.fitness(merged, T_ref_obj_final)
        T_cam0_obj = np.linalg.inv(T_ref_cam[0]) @ T_ref_obj_final
        see_through = self.see_through(frames[0], T_cam0_obj)
        timings["vote_and_refine_s"] = time.perf_counter() - t0

        reasons = []
        limits = self.accept
        if fitness < limits.min_fitness:
            reasons.append(f"the model explains {fitness:.0%} of the crop (< {limits.min_fitness:.0%})")
        if rmse > limits.max_rmse_m:
            reasons.append(f"inlier RMSE {rmse * 1e3:.1f} mm (> {limits.max_rmse_m * 1e3:.1f} mm)")
        if see_through > limits.max_see_through:
            reasons.append(f"the camera sees through {see_through:.0%} of the model's visible surface "
                           f"(> {limits.max_see_through:.0%})")
        return LocateResult(
            name=self.name, T_cam_obj=T_cam0_obj, T_base_obj=T_ref_obj_final if in_base else None,
            fitness=fitness, inlier_rmse_m=rmse, see_through=see_through,
            votes=sum(results[i].votes for i in winner), total_votes=sum(h.votes for h in results),
            frames_agreeing=len(winner), frames=len(frames), accepted=not reasons, reason="; ".join(reasons),
            timings_s=timings)

    def _group(self, T_ref_obj: list[np.ndarray], results: list[Hypothesis]) -> list[list[int]]:
        """Greedy grouping, most-voted first: each ungrouped result takes in every ungrouped result
        within SAME_POSE_REL of the diameter (ADD-S, both ways)."""
        limit = SAME_POSE_REL * self.diameter_m
        order = sorted(range(len(results)), key=lambda i: (-results[i].votes, -results[i].score))
        groups, taken = [], set()
        for i in order:
            if i in taken:
                continue
            group = [j for j in order if j not in taken and (
                j == i or max(self.surface_distance(T_ref_obj[i], T_ref_obj[j]),
                              self.surface_distance(T_ref_obj[j], T_ref_obj[i])) < limit)]
            taken.update(group)
            groups.append(group)
        return groups

    def _look_alike_turns(self) -> list[np.ndarray]:
        """Turns S (4x4, in O) by multiples of SYMMETRY_STEP_DEG about the model's near-symmetry
        axes that move its surface by less than LOOK_ALIKE_REL of the diameter on average (PPF votes
        may not tell them apart) and are no exact symmetry (some point lands more than two ICP voxels
        off the surface, so the fit can tell them apart).

        The axes: the model's own and its principal axes through its centroid, each then put where
        the model is most symmetric about it (:meth:`_symmetry_axis`). Through the centroid alone a
        mug's axis is 4 mm off (its handle), a turn moves it by up to 8 mm, and ICP then settles
        with the model's wall on the crop's other wall surface (the wall is 5 mm thick)."""
        points = np.asarray(self._fine_model.points)
        centroid = points.mean(0)
        _, principal = np.linalg.eigh(np.cov((points - centroid).T))
        directions: list[np.ndarray] = []
        for a in np.vstack([np.eye(3), principal.T]):
            if all(abs(a @ b) < np.cos(np.radians(SYMMETRY_STEP_DEG / 2)) for b in directions):
                directions.append(a)               # skip a principal axis that is one of O's axes
        angles = np.radians(np.arange(SYMMETRY_STEP_DEG, 360.0 - 1e-6, SYMMETRY_STEP_DEG))
        mean_limit, exact_limit = self.diameter_m * LOOK_ALIKE_REL, 2 * self.diameter_m * ICP_VOXEL_REL
        turns = []
        for direction in directions:
            axis, center = self._symmetry_axis(direction, centroid)
            for angle in angles:
                S = _turn(axis, angle, center)
                distance, _ = self._model_tree.query(self._surface_obj @ S[:3, :3].T + S[:3, 3])
                if distance.mean() < mean_limit and distance.max() > exact_limit:
                    turns.append(S)
        return turns

    def _symmetry_axis(self, direction: np.ndarray, centroid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(direction, point) of the axis near ``direction`` through ``centroid`` about which the
        model best maps onto itself: its half-turn copy registered onto it by ICP (open3d), the
        axis read off the result. Kept as given when the registered turn is no half-turn any more."""
        reg = o3d.pipelines.registration
        result = reg.registration_icp(self._coarse_model, self._fine_model, self.diameter_m * ICP_COARSE_DISTANCE_REL,
                                      _turn(direction, np.pi, centroid), reg.TransformationEstimationPointToPlane(),
                                      reg.ICPConvergenceCriteria(max_iteration=ICP_ITERATIONS))
        R, t = result.transformation[:3, :3], result.transformation[:3, 3]
        rotvec = Rotation.from_matrix(R).as_rotvec()
        if abs(np.linalg.norm(rotvec) - np.pi) > np.radians(SYMMETRY_STEP_DEG):
            return direction, centroid
        axis = rotvec / np.linalg.norm(rotvec)
        axis = axis if axis @ direction > 0 else -axis
        # Points c on the axis satisfy (I - R) c = t; the least-squares one nearest the centroid.
        c, *_ = np.linalg.lstsq(np.eye(3) - R, t - (np.eye(3) - R) @ centroid, rcond=None)
        return axis, centroid + c


def crop_region(frame: RGBD, mask: np.ndarray | None, bbox_px: tuple[int, int, int, int] | None) -> np.ndarray:
    """The (H, W) boolean region: the mask, the box, or both intersected."""
    h, w = frame.shape
    if mask is None and bbox_px is None:
        raise KnownObjectError("give the object's mask or its bounding box (or both)")
    region = np.ones((h, w), dtype=bool)
    if mask is not None:
        mask = np.asarray(mask)
        if mask.shape != (h, w):
            raise KnownObjectError(f"the mask is {mask.shape}, the frame {(h, w)}")
        region &= mask.astype(bool)
    if bbox_px is not None:
        try:
            u0, v0, u1, v1 = (int(round(float(x))) for x in bbox_px)
        except (TypeError, ValueError):
            raise KnownObjectError(f"bbox_px must be four numbers (u_min, v_min, u_max, v_max), got {bbox_px!r}") from None
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, w), min(v1, h)
        if u1 <= u0 or v1 <= v0:
            raise KnownObjectError(f"the bounding box {tuple(bbox_px)} holds no pixel of the {w}x{h} image")
        box = np.zeros((h, w), dtype=bool)
        box[v0:v1, u0:u1] = True
        region &= box
    return region


def _per_frame(mask, n: int) -> list[np.ndarray | None]:
    if mask is None or (isinstance(mask, np.ndarray) and mask.ndim == 2):
        return [mask] * n
    masks = list(mask)
    if len(masks) != n:
        raise KnownObjectError(f"{len(masks)} masks for {n} frames: give one mask, or one per frame")
    return masks


def _turn(axis: np.ndarray, angle_rad: float, center: np.ndarray) -> np.ndarray:
    """The 4x4 turn by ``angle_rad`` about the line through ``center`` along the unit ``axis``."""
    S = np.eye(4)
    S[:3, :3] = Rotation.from_rotvec(axis * angle_rad).as_matrix()
    S[:3, 3] = center - S[:3, :3] @ center
    return S


def _thinned(pc: o3d.geometry.PointCloud, voxel_m: float) -> o3d.geometry.PointCloud:
    """Voxel-downsampled, with the averaged normals made unit again."""
    out = pc.voxel_down_sample(voxel_m)
    out.normalize_normals()
    return out


def _ppf_array(pc: o3d.geometry.PointCloud) -> np.ndarray:
    """The (N, 6) float32 xyz + normal array the OpenCV detector takes."""
    return np.hstack([np.asarray(pc.points), np.asarray(pc.normals)]).astype(np.float32)

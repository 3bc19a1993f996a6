"""Every constant of the grasp pose refinement (dissertation chapter 6).

The gripper's own geometry (w_gr, h_gr, z_gr1, z_gr2, d_c, d_gd, w_pyroi, z_pyroi, g_fw, g_fl,
g_pz, g_fz and the collision boxes) lives in :mod:`services.core.gripper` and is read from
there; this module holds the refinement's thresholds. Each value names its equation or section.
Where chapter 6 gives no number the value is marked [choice] and the comment says why.

The thresholds an operator may tune on a deployed system are the fields of
:class:`RefinementParams` at the end (the refine service's ``[refinement]`` settings); the rest
are module constants, fixed by the dissertation or tied to the cloud's resolution.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from services.core.arm import PREGRASP_DISTANCE_M
from services.refine.quality import DEFAULT_QUALITY, QualityParams

# --- 6.1 grasp direction refinement ---------------------------------------------------------------
DIRECTION_ITERATIONS = 4
"""n of eq. (6.3): pitch-then-yaw iterations (sec. 6.1.2: "the maximum iterations ... to be 4")."""

PITCH_TOTAL_MAX_RAD = math.radians(35.0)
"""Largest pitch change over all iterations, set for Contact-GraspNet poses (sec. 6.1.2)."""

PITCH_STEP_MAX_RAD = PITCH_TOTAL_MAX_RAD / DIRECTION_ITERATIONS
"""theta_pmax of eq. (6.12): 35/4 deg = 0.1527 rad per iteration (sec. 6.1.2)."""

ANGLE_SIMILARITY_RAD = 0.175
"""Two angles closer than this (10 deg) are 'similar': eqs. (6.13), (6.15), (6.16)."""

YAW_MAX_CONFIDENT_RAD = 0.35
"""theta_ymax1 of eq. (6.15): yaw limit when the left and right contact angles agree."""

YAW_MAX_UNSURE_RAD = 0.17
"""theta_ymax2 of eq. (6.15): yaw limit when they do not."""

YAW_TOTAL_MAX_RAD = YAW_MAX_CONFIDENT_RAD
"""[choice] Largest yaw change over all iterations. Sec. 6.1 limits every parameter's change "to
prevent drastic grasp direction change caused by data noise" but gives the yaw only the limits per
iteration; without a total, the iterations can drift on a surface of revolution seen from part of
its sides (it looks the same after any turn, so the same turn is asked again): side grasps of
cans and bottles in the simulated world turned by 26 to 59 deg. One confident iteration's worth,
like the pitch's 35 deg in all."""

NO_DATA_NEGATIVE = -2.0
"""The special value of theta^- when a surface segment has too few points (sec. 6.1.1)."""

NO_DATA_POSITIVE = 2.0
"""The special value of theta^+ (sec. 6.1.1)."""

SLICE_THICKNESS_M = 0.005
"""[choice] Thickness of the first-level volumes (slices along the main discretization axis,
sec. 6.1.1). 5 mm: thin enough that a slice of a curved object is close to one 2-D outline,
thick enough to hold a few points of a fused cloud voxelized at 2 to 3 mm. Slices split the
refined ROI evenly, so the real thickness is within a factor 2 of this."""

SURFACE_BIN_M = 0.002
"""[choice] Size of the second-level volumes along the second discretization axis (sec. 6.1.1):
about the point spacing of a fused D435 cloud, so most bins hold a surface point; the 22 mm of
h_gr give 11 bins, enough for a segment on either side of the separation point."""

SEPARATION_TOLERANCE_M = 0.002
"""[choice] The separation point (sec. 6.1.1: the surface point nearest the palm, resp. with the
smallest / largest x) is taken as the middle one (median along the surface) of the surface points
within this distance of that extreme: about twice the noise of a fused cloud. On a flat face the
single nearest point is wherever the noise put it, often at one end of the face, which leaves one
segment empty and the other with the noise's bias (angles of a few degrees, all of one sign)
as the turn; a real tilt larger than the noise still puts the separation point at the face's end."""

MIN_SEGMENT_POINTS = 4
"""[choice] Fewest surface points a segment needs for an inclination angle; fewer gives the
special value ('not enough data points', sec. 6.1.1). Four points span at least 6 mm at
SURFACE_BIN_M: with fewer, the sliver of a face at the edge of the ROI (a too-shallow pose sees
only the top few mm of an object's sides) turned the gripper by the noise."""

MIN_SLICE_FRACTION = 0.5
"""[choice] A side of a surface gets an angle only if at least this fraction of the slices that
hold surface points have one for it; else the special value wins. Sec. 6.1.1 removes "outlier
pieces" without a rule; a one-sided bump or a slice seen through to a back face gives a few
slices an angle that the rest of the surface does not have."""

KDE_BANDWIDTH_RAD = math.radians(5.0)
"""[choice] Gaussian kernel bandwidth of the angle clustering (sec. 6.1.1): half the 10 deg
similarity threshold, so two angles the dissertation calls different form two clusters."""

KDE_GRID_STEP_RAD = math.radians(1.0)
"""[choice] The 1-D density is evaluated on this grid over [-pi/2, pi/2] (eq. 6.11's range); a
fifth of the bandwidth, so binning moves a cluster centre by at most 0.5 deg, a twentieth of the
10 deg similarity threshold."""

KDE_PEAK_FRACTION = 0.2
"""[choice] A local density maximum is a cluster centre only if it reaches this fraction of the
highest one, so one stray point far from the rest does not make the 'smallest' cluster."""

# --- 6.2 pose projection parameters coarse adjustment ----------------------------------------------
ROLL_ITERATIONS = 3
"""Iterations of the roll adjustment (sec. 6.2: "The iteration number is set to 3")."""

CONTACT_BIN_M = 0.002
"""[choice] Bins along y of the grasp region in which the object's left and right contact
profiles (the points nearest to each finger) are found; as SURFACE_BIN_M."""

CONTACT_BAND_M = 0.003
"""[choice] A profile point within this distance (along x) of the primary contact belongs to the
contact surface the finger meets first: about twice the depth noise of a fused cloud."""

MIN_CONTACT_BINS = 3
"""[choice] A contact surface's line is fitted to at least this many profile bins (the nearest to
the finger when fewer lie within CONTACT_BAND_M): two noisy points make a poor direction."""

Y_SHIFT_MAX_M = 0.022
"""[choice] Largest y change of sec. 6.2 (criterion 3): one finger width h_gr. Further and the
fingers may leave the part of the object they were put on."""

Y_SHIFT_STEP_M = 0.001
"""[choice] Resolution of the y change: 1 mm, below the cloud's noise."""

Y_SHIFT_MIN_OBJECT_FRACTION = 0.5
"""[choice] A y change must keep at least this fraction of the object points that were in the
grasp region, so moving away from a neighbour never means letting go of the object."""

Y_SHIFT_MIN_CLEARED_FRACTION = 0.5
"""[choice] A y change is made only if it at least halves the obstacle points in the collision
boxes: a few table points leaving a finger box as it slides (the pose is too deep, which the depth
refinement fixes) are no reason to move; a neighbour in the boxes is."""

OBJECT_EXCLUSION_RADIUS_M = 0.004
"""[choice] Scene points this close to an object point are the object itself, not an obstacle
(the scene cloud usually contains the object); about the cloud's noise."""

# --- 6.4.1 object silhouette extraction ------------------------------------------------------------
SILHOUETTE_DEPTH_M = 0.5
"""The object points are projected as if at this depth (sec. 6.4.1)."""

SILHOUETTE_FOCAL_PX = 615.0
"""[choice] Focal length of the projection's pinhole model: the D435 colour stream at 640 x 480
(the simulated camera's). With SILHOUETTE_DEPTH_M one pixel is 0.81 mm, the 85 mm opening is
105 px and the 22 mm finger 27 px: the size range the quality measure was tuned on (Fig. 3.14)."""

SILHOUETTE_PIXEL_M = SILHOUETTE_DEPTH_M / SILHOUETTE_FOCAL_PX
"""Size of one silhouette pixel in the projection plane."""

SILHOUETTE_ROI_WIDTH_M = 0.2
"""[choice] w_sroi of eq. (6.31): twice w_pyroi, so the silhouette holds the grasped part and an
open gripper's width around any pose Algorithm 6.2 visits."""

SILHOUETTE_ROI_HEIGHT_M = 0.2
"""[choice] h_sroi of eq. (6.31), as w_sroi: the skeleton may lead the pose along y as well."""

FILL_RADIUS_M = 0.006
"""[choice] r of Algorithm 6.1: about twice the point spacing of a fused cloud (2 to 3 mm), so
a point on a surface has more than 5 neighbours and the hulls close the gaps between points."""

POINT_CELL_PX = 2
"""[choice] The projected points are thinned to one per POINT_CELL_PX x POINT_CELL_PX pixel cell
(1.6 mm) before Algorithm 6.1. A fused cloud is sampled every 2-3 mm, so a cell rarely holds two
points of one surface; but an object's sides project onto its outline in a dense band. The hulls
(drawn at full resolution through the kept points) change by at most a pixel and the fill costs
about 40 % less."""

FILL_MIN_NEIGHBOURS = 5
"""Algorithm 6.1 line 3: a point with at most this many neighbours (itself not counted) is an
outlier."""

# --- 6.4.2 grasp quality measure-based refinement --------------------------------------------------
SKELETON_DIRECTION_RADIUS_PX = 12
"""[choice] The skeleton's local direction at a point is that of the skeleton points within this
radius (about half the finger width, 10 mm): a pose across the skeleton is one of the two rolls
tried at each point."""

# --- input checks ---------------------------------------------------------------------------------
MIN_OBJECT_POINTS = 10
"""[choice] An object cloud with fewer (finite) points is refused: not enough for any ROI."""

MAX_COORDINATE_M = 5.0
"""[choice] A point or pose farther than this from the base is refused: a wheelchair arm reaches
about 1 m and a D435 sees about 3 m, so it is a unit or frame mistake (millimetres, camera frame)."""

ROTATION_TOLERANCE = 1e-5
"""[choice] T_base_grasp's rotation must be orthonormal (R^T R = I, det +1) to this tolerance:
poses from float32 messages are good to about 1e-7."""

# --- the support the object stands on (tabletop assumption) ------------------------------------------
SUPPORT_DISTANCE_M = 0.005
"""[choice] RANSAC band of the support plane in the scene cloud: 2.5 sigma of the D435's depth noise
at 0.7 m, the detector's value (services/detect/antipodal.py, plane_distance_m). A scene point within
this band of the fitted plane is the support itself: the plane, fitted to thousands of such points
(open3d refits it to its inliers, so its height is good to a fraction of a millimetre), stands for
them in every depth limit and collision test, and the highest noisy one no longer does (issue 13,
defect 4). The price: a neighbour thinner than this band beside the fingertips counts as table."""

HIDDEN_SIDE_CELL_M = 0.003
"""[choice] Grid cell of the object's filled-in sides: the fused cloud's point spacing (2 to 3 mm)."""

HIDDEN_SIDE_MIN_M = 0.01
"""[choice] An object's side is filled in (``support.hidden_object_points``) where the cloud shows
none of it over more than this height. The fused object cloud leaves out its lowest few millimetres
(the vision service's support band is 4 mm, plus depth noise), where the filled-in table already
stops a finger; an object right under both top-down view poses shows no side at all (issue 13,
defect 8: a 6 cm cube came as its top face, 5-7 mm thick)."""

SUPPORT_BACKOFF_MAX_M = PREGRASP_DISTANCE_M
"""[choice] The depth refinement backs a pose out along its approach at most this far to keep the
gripper above the support: the arm's pre-grasp distance (services/core/arm.py). A nearly level approach
whose boxes already reach below the table would otherwise be backed out metres (dz = -2.76 m seen,
a refined grasp 4 m from the object); such a pose stays in collision and the pipeline backs off to an
earlier stage that is clear."""


# --- the thresholds an operator may tune (settings of the refine service) ---------------------------
SKELETON_FIRST_CHUNKS = (8, 24)
"""[choice] Algorithm 6.2 visits the sorted skeleton points in order and usually stops early; the
points are scored in batches of these cumulative sizes (vectorized), then the rest up to the
iteration limit, and later batches are only scored if no earlier point reached the threshold. The
result equals a one-by-one loop."""


@dataclass(frozen=True)
class RefinementParams:
    """The refinement's tunable thresholds; ``[refinement]`` in the refine service's settings."""

    score_threshold: float = 0.95
    """Algorithm 6.2 stops at a pose scoring above this (sec. 6.4.2)."""
    max_skeleton_iterations: int = 100
    """Algorithm 6.2 warns and stops once the iteration count exceeds this (line 15)."""
    quality_lines: int = 10
    """[choice] n, the grasp lines of the quality measure (eq. 3.3); chapter 6 gives none. 10 lines
    over the 27 px finger sample it every 3 px (2.4 mm), finer than the cloud."""
    near_point_rounds: int = 2
    """[choice] 'Find the best grasp near point' (Algorithm 6.2 line 7): how many times a pose is
    moved by its translation predictor and turned by its rotation predictor (sec. 6.4.2: "adjusted
    based on the object translation and rotation features") and scored again; the best pose seen is
    kept. Two rounds: a second barely changes a pose once the first has centred and turned it."""
    depth_clearance_m: float = 0.002
    """[choice] Taken off dz_max1 and dz_max2 (eqs. 6.28, 6.29): a pose exactly touching a noisy
    point (sigma about 1 mm) is a collision half of the time."""
    max_grasp_to_object_m: float = 0.15
    """[choice] When no object point lies within this distance of the contact centre (d_c along the
    approach), no ROI of chapter 6 reaches the object (the farthest, depth ROI-1, ends 0.144 m ahead
    of the origin): the pose is returned unchanged with a warning."""
    support_tolerance_m: float = 0.001
    """[choice] How far a gripper box may dip below the fitted support before the pose counts as in
    collision: the simulated driver's own limit (services/sim/world.py, table_clearance_m)."""
    support_clearance_m: float = 0.001
    """[choice] The depth refinement stops the lowest gripper box this far above the fitted support
    plane (not above the highest noisy table point: that left the fingertips 4-5 mm up, over a 3 mm
    spoon handle; issue 13, defect 4). 1 mm: twice the plane's height error at 3 mm of depth noise,
    and it leaves 2 mm of a 3 mm handle between the fingertips."""
    middle_margin_m: float = 0.010
    """[choice] d_gd is "empirically picked, based on the size of the target objects" (sec. 6.3, eq.
    6.23): here the fingertips go at least d_gd past the object's nearest point and at least this far
    past the middle of the section between the fingers (half its width behind the nearest point: the
    axis of a can or bottle grasped from the side, the centre of a ball). At d_gd alone the fingertips
    stopped 3-6 mm short of a can's axis and squeezed it out (issue 13, defect 6); 10 mm past puts the
    pads about 17 deg behind the axis of a 33 mm can, beyond a few millimetres of noise."""
    min_refinable_points: int = 100
    """[choice] With fewer object points the initial grasp is kept (``KeptInitial.TOO_FEW_OBJECT_POINTS``):
    no stage can tell a surface from noise. The smallest objects of the simulated set (golf ball,
    25 mm box, spoon) give 700-1000 points fused at 2.5 mm; a 54-point fragment moved a held grasp 6 cm
    onto nothing (issue 13, defect 5)."""
    quality: QualityParams = field(default=DEFAULT_QUALITY)
    """The chapter-3 measure's tunable values (``[refinement.quality]``): Algorithm 6.2 scores with
    them, and so does the refine service's ``refine/quality`` query, so both measure alike."""

    def __post_init__(self) -> None:
        if not 0.0 < self.score_threshold <= 1.0:
            raise ValueError(f"score_threshold must be in (0, 1], got {self.score_threshold}")
        for name in ("max_skeleton_iterations", "quality_lines"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0 <= self.near_point_rounds <= 10:
            raise ValueError(f"near_point_rounds must be in [0, 10], got {self.near_point_rounds}")
        if not MIN_OBJECT_POINTS <= self.min_refinable_points <= 100_000:
            raise ValueError(f"min_refinable_points must be in [{MIN_OBJECT_POINTS}, 100000], got {self.min_refinable_points}")
        for name, top in (("depth_clearance_m", 0.02), ("max_grasp_to_object_m", 1.0), ("support_tolerance_m", 0.02),
                          ("support_clearance_m", 0.02), ("middle_margin_m", 0.05)):
            if not 0.0 <= getattr(self, name) <= top:
                raise ValueError(f"{name} must be in [0, {top}] m, got {getattr(self, name)}")

    @property
    def skeleton_chunks(self) -> tuple[int, ...]:
        """Cumulative batch sizes of Algorithm 6.2's skeleton points (SKELETON_FIRST_CHUNKS)."""
        end = self.max_skeleton_iterations + 1
        return tuple(c for c in SKELETON_FIRST_CHUNKS if c < end) + (end,)


DEFAULT_PARAMS = RefinementParams()

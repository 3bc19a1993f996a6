"""The arm as every service must agree on it: where the gripper may go, how fast, and how a grasp is
carried out (heights, speeds, waits).

One :class:`ArmDescription` per robot, set in each service's settings (the ``arm`` field of the
motion, detect and sim configs): motion checks its commands against it, detect drops grasps outside
it, the simulated driver enforces it, and the grasp execution (``services/core/execution.py``)
takes its heights, speeds and timeouts from it. Positions are of the gripper frame G's origin in
the base frame B, in metres.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from schemas.driver import ArmState
from services.core.collision import gripper_boxes, lowest_point_m
from services.core.gripper import GRIPPER, Gripper2F85

#: The table top's height in the base frame B (m): B's origin lies on the table top (z up).
TABLE_TOP_Z_M = 0.0

PREGRASP_DISTANCE_M = 0.1
"""The pre-grasp pose stands this far back along the approach direction: "the distance is set to
0.1 meters" [diss. 7.2, before Fig. 7.4; the virtual sphere's radius after Fig. 7.5; sec. 8.3]."""


def _finite_triple(value: tuple[float, ...], name: str) -> None:
    if len(value) != 3 or not all(math.isfinite(v) for v in value):
        raise ValueError(f"{name} must be 3 finite numbers (x, y, z), got {value!r}")


@dataclass(frozen=True)
class WorkspaceBox:
    """An axis-aligned box in the base frame B (m) that the origin of G must lie in.

    [choice] The default is the tabletop in front of the arm: 0.1-0.9 m ahead, +-0.55 m across,
    0-0.7 m above the table top (z = 0 in B); it covers the simulated 0.7 x 1.0 m table centred
    0.5 m ahead."""

    lo_m: tuple[float, float, float] = (0.1, -0.55, 0.0)
    hi_m: tuple[float, float, float] = (0.9, 0.55, 0.7)

    def __post_init__(self) -> None:
        _finite_triple(self.lo_m, "lo_m")
        _finite_triple(self.hi_m, "hi_m")
        if not all(lo < hi for lo, hi in zip(self.lo_m, self.hi_m)):
            raise ValueError(f"lo_m must be below hi_m on every axis, got {self.lo_m} and {self.hi_m}")

    def contains(self, positions_base_m: np.ndarray) -> np.ndarray:
        """(N,) whether each of (N, 3) positions (or one (3,)) lies in the box, bounds included."""
        p = np.atleast_2d(np.asarray(positions_base_m, dtype=float))
        return np.all((p >= self.lo_m) & (p <= self.hi_m), axis=1)


@dataclass(frozen=True)
class ArmDescription:
    """One arm: its workspace and limits, and the parameters of grasp execution (SI units, frame B)."""

    # --- where the gripper may go --------------------------------------------------------------
    workspace: WorkspaceBox = field(default_factory=WorkspaceBox)
    """Where G may go (see :class:`WorkspaceBox` for the default)."""
    reach_m: float = 0.902
    """Largest distance of G from the base origin [Kinova Gen3 data sheet: 902 mm reach]."""
    table_clearance_m: float = -0.001
    """[choice] the gripper's collision boxes may reach this far above (negative: below) the table
    top: a pad may press 1 mm into it, as fingertips resting on a table do."""

    # --- Cartesian limits of G ----------------------------------------------------------------
    max_speed_mps: float = 0.5
    """[Kinova Gen3 data sheet] largest Cartesian speed."""
    max_accel_mps2: float = 1.0
    """[choice] a gentle ramp: 0.5 m/s reached in 0.5 s."""
    max_angular_speed_rps: float = 1.0
    """[choice] about 57 deg/s."""
    max_angular_accel_rps2: float = 3.0
    """[choice]"""
    max_deadman_s: float = 1.0
    """[choice] longest a velocity command may run unrenewed before the arm brakes."""

    # --- grasp execution (sec. 7.1, the trial protocol of sec. 8.3.1) --------------------------
    pregrasp_distance_m: float = PREGRASP_DISTANCE_M
    """[diss. 7.2, 8.3] back-off of the pre-grasp pose along the approach direction."""
    transit_height_m: float = 0.25
    """[choice] z in B of the travel between poses: clears every object of the library."""
    lift_height_m: float = 0.10
    """[choice] as in DESIGN.md's measured experiment: a hand's width off the table."""
    transit_speed_mps: float = 0.25
    """[choice] half the speed limit: fast in free space, but gentle."""
    approach_speed_mps: float = 0.05
    """[choice] the slower of the two speeds used before (motion 0.05, the sim trial 0.1 m/s): a
    fingertip that grazes the object over the last 0.1 m pushes it half as fast, and the arm's
    protective stop trips before the object is shoved away; it costs 1 s per grasp."""
    lift_speed_mps: float = 0.10
    """[choice] 1 s for the lift: slow enough that a held object is not jerked out of the pads."""
    close_settle_s: float = 0.2
    """[choice] after the fingers stop: contacts settle before the lift (and the trial measures)."""
    holding_min_width_m: float = 0.001
    """[choice] fingers stopped closer than this met each other: they hold nothing."""
    reached_tolerance_m: float = 0.003
    """[choice] a pose counts as reached within this distance ..."""
    reached_tolerance_rad: float = math.radians(2.0)
    """[choice] ... and this angle."""
    move_timeout_s: float = 20.0
    """[choice] longest wait for one straight-line move: 2.5 m at the transit speed."""
    gripper_timeout_s: float = 6.0
    """[choice] longest wait for the gripper to open or close (a 2F-85 stroke takes under 1 s)."""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float | int) and not math.isfinite(value):
                raise ValueError(f"{f.name} must be finite, got {value!r}")
        positive = ("reach_m", "max_speed_mps", "max_accel_mps2", "max_angular_speed_rps", "max_angular_accel_rps2",
                    "max_deadman_s", "transit_speed_mps", "approach_speed_mps", "lift_speed_mps",
                    "reached_tolerance_m", "reached_tolerance_rad", "move_timeout_s", "gripper_timeout_s")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("pregrasp_distance_m", "lift_height_m", "close_settle_s", "holding_min_width_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        for name in ("transit_speed_mps", "approach_speed_mps", "lift_speed_mps"):
            if getattr(self, name) > self.max_speed_mps:
                raise ValueError(f"{name} ({getattr(self, name)}) exceeds max_speed_mps ({self.max_speed_mps})")
        if not self.workspace.lo_m[2] <= self.transit_height_m <= self.workspace.hi_m[2]:
            raise ValueError(f"transit_height_m ({self.transit_height_m}) must lie within the workspace's z range "
                             f"{self.workspace.lo_m[2]}..{self.workspace.hi_m[2]}")

    def reachable(self, positions_base_m: np.ndarray) -> np.ndarray:
        """(N,) whether each position of G (N, 3) is inside the workspace box and within reach."""
        p = np.atleast_2d(np.asarray(positions_base_m, dtype=float))
        return self.workspace.contains(p) & (np.linalg.norm(p, axis=1) <= self.reach_m)

    def position_problem(self, position_base_m: np.ndarray) -> str | None:
        """Why G may not go to this position, or None if it may."""
        p = np.asarray(position_base_m, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            return f"the position must be 3 finite numbers, got {p.tolist()}"
        if self.reachable(p)[0]:
            return None
        ws = self.workspace
        return (f"position {np.round(p, 4).tolist()} is outside the workspace {ws.lo_m}..{ws.hi_m} "
                f"(reach {self.reach_m} m)")


def pose_problem(arm: ArmDescription, T_base_gripper: np.ndarray, gripper: Gripper2F85 = GRIPPER,
                 table_top_z_m: float = TABLE_TOP_Z_M) -> str | None:
    """Why the gripper may not go to this pose, or None if it may: a rigid transform, G's origin in
    the workspace and reach, and no gripper box below the table top (``arm.table_clearance_m``).

    The one check of a target pose: the motion service runs it on every waypoint of a command
    before anything moves, and the arm driver (the simulated world) runs it again on each move."""
    T = np.asarray(T_base_gripper, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        return f"T_base_gripper must be a finite 4x4 matrix, got shape {T.shape}"
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0 or not np.allclose(T[3], [0, 0, 0, 1]):
        return "T_base_gripper is not a rigid transform (rotation not orthonormal or last row not 0 0 0 1)"
    problem = arm.position_problem(T[:3, 3])
    if problem is not None:
        return problem
    lowest = float(lowest_point_m(T, gripper_boxes(gripper=gripper), offset_m=-table_top_z_m)[0])
    if lowest < arm.table_clearance_m:
        return f"the gripper would reach {lowest:.4f} m below the table top"
    return None


def at_pose(state: ArmState, T_base_target: np.ndarray, arm: ArmDescription) -> bool:
    """Whether the arm is still at the target pose, within the arm's tolerances: a move has finished."""
    T = state.T_base_gripper.matrix()
    target = np.asarray(T_base_target)
    cos = (np.trace(T[:3, :3].T @ target[:3, :3]) - 1) / 2
    return (not state.moving and float(np.linalg.norm(T[:3, 3] - target[:3, 3])) < arm.reached_tolerance_m
            and float(np.arccos(np.clip(cos, -1.0, 1.0))) < arm.reached_tolerance_rad)


#: A measured state may move this much faster than the arm's limits between two samples: the
#: gripper follows its controller's target through a compliant wrist and overshoots a little
#: [choice: twice the limit] ...
CONTINUITY_SPEED_FACTOR = 2.0
#: ... plus this much, for measurement noise and rounding of the stamps [choice: 5 mm, 0.05 rad].
CONTINUITY_SLACK_M = 0.005
CONTINUITY_SLACK_RAD = 0.05


def state_discontinuity(previous: ArmState, state: ArmState, arm: ArmDescription,
                        max_stamp_step_s: float) -> str | None:
    """Why ``state`` cannot follow ``previous`` from one arm, or None if it can.

    One arm's stream has increasing stamps, no gap in its own clock longer than
    ``max_stamp_step_s`` (the silence a reader tolerates), and no move faster than the arm can
    make. A second publisher on the key, a replayed or forged sample, or a driver that restarted
    breaks one of these.
    """
    dt = state.stamp_s - previous.stamp_s
    if not dt > 0:
        return f"the arm state's stamp went from {previous.stamp_s:.4f} s to {state.stamp_s:.4f} s (not increasing)"
    if dt > max_stamp_step_s:
        return f"the arm state's clock jumped {dt:.3f} s ahead (more than {max_stamp_step_s:g} s)"
    a, b = previous.T_base_gripper.matrix(), state.T_base_gripper.matrix()
    moved_m = float(np.linalg.norm(b[:3, 3] - a[:3, 3]))
    limit_m = CONTINUITY_SPEED_FACTOR * arm.max_speed_mps * dt + CONTINUITY_SLACK_M
    if moved_m > limit_m:
        return (f"the gripper jumped {moved_m * 1e3:.1f} mm in {dt * 1e3:.1f} ms "
                f"(the arm moves at most {arm.max_speed_mps:g} m/s)")
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2
    turned_rad = float(np.arccos(np.clip(cos, -1.0, 1.0)))
    limit_rad = CONTINUITY_SPEED_FACTOR * arm.max_angular_speed_rps * dt + CONTINUITY_SLACK_RAD
    if turned_rad > limit_rad:
        return (f"the gripper turned {math.degrees(turned_rad):.1f} deg in {dt * 1e3:.1f} ms "
                f"(the arm turns at most {arm.max_angular_speed_rps:g} rad/s)")
    return None

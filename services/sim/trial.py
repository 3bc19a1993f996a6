"""The grasp trial of dissertation sec. 8.3.1 (step 8), in the simulated world, and batches of trials.

One trial: from the current scene (at rest), the robot's own grasp execution
(``services/core/execution.py``, the sequence the motion service runs, here in process through
``services/sim/driver.py``): pre-grasp, approach, close; right after closing measure the object's
movement with its virtual localization card (planar translation of the card centre, rotation of
the card about the vertical, tilt = the largest elevation of the card's corners); lift and hold for
3 s in all; success ("measured") if the object is still held. Heights, speeds and waits are the world's
arm description (``world.arm``). A measured success is "observed unstable" when the object slipped or turned
in the hand during the lift by more than the thresholds below; the dissertation recorded such
grasps as observed failures (Fig. 8.12).
"""
from __future__ import annotations

import csv
import json
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Iterable

import numpy as np
from scipy.spatial.transform import Rotation

from schemas.driver import ArmState
from schemas.errors import CallTimeout, Unsafe
from services.core.arm import ArmDescription
from services.core.execution import execute_grasp
from services.core.gripper import GRIPPER
from services.sim.driver import SimArmDriver
from services.sim.world import TABLE_TOP_Z_M, CommandError, ObjectState, SimWorld


@dataclass(frozen=True)
class TrialConfig:
    """What the trial measures; how the grasp is executed is the world's arm description."""

    lift_total_s: float = 3.0            # [diss. 8.3.1 step 8] "the robot lifts the object for 3 seconds":
                                         # 3 s from the start of the lift, the lift itself included
    held_min_rise_m: float = 0.05        # [choice] held = rose at least half the lift and touches a finger
    slip_limit_m: float = 0.010          # [choice] observed unstable: moved > 10 mm in the hand ...
    turn_limit_rad: float = float(np.radians(10.0))  # [choice] ... or turned > 10 deg in the hand
    fingertip_clearance_m: float = 0.0015  # [choice] the default grasp keeps the fingertips this high


@dataclass(frozen=True)
class TrialResult:
    object: str
    class_name: str
    seed: int | None
    grasp_xyz_m: tuple[float, float, float]         # T_base_gripper position
    grasp_xyzw: tuple[float, float, float, float]   # T_base_gripper orientation
    width_m: float                                  # pre-grasp opening
    translation_m: float                            # card centre travel in the table plane, after closing
    rotation_rad: float                             # card rotation about the vertical, after closing
    tilt_m: float                                   # largest card corner elevation, after closing
    width_after_close_m: float                      # 0 = closed on nothing
    collision: bool                                 # the execution stopped short: the arm hit something (a
                                                    # protective stop) or was held off its target
    success: bool                                   # measured: still held after the 3 s lift
    slip_m: float                                   # travel in the hand during the lift, at the contact centre
    turn_rad: float                                 # object rotation in the gripper frame during the lift
    observed_unstable: bool
    observed_success: bool
    sim_s: float
    wall_s: float


def top_down_grasp(obj: ObjectState, cfg: TrialConfig = TrialConfig()) -> np.ndarray:
    """The default grasp: top-down over the centre of the object's card, closing across its narrow side,
    the fingertips d_gd (sec. 6.3) below the object's top but never lower than the clearance."""
    corners = obj.card_corners_base
    center = corners.mean(0)
    ax, ay = corners[1] - corners[0], corners[3] - corners[0]
    x_G = ax if np.linalg.norm(ax) <= np.linalg.norm(ay) else ay
    x_G = np.r_[x_G[:2], 0] / np.linalg.norm(x_G[:2])
    z_G = np.array([0, 0, -1.0])
    top = obj.bounds_base[1, 2]
    tip_z = max(top - GRIPPER.desired_grasp_depth_m, TABLE_TOP_Z_M + cfg.fingertip_clearance_m)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x_G, np.cross(z_G, x_G), z_G])
    T[:3, 3] = (center[0], center[1], tip_z + GRIPPER.fingertip_z_m)
    return T


def side_grasp(obj: ObjectState, height_m: float, approach_xy: tuple[float, float] = (1.0, 0.0),
               axis_depth_m: float = 0.005) -> np.ndarray:
    """A horizontal grasp at height_m above the table towards the object's vertical axis, finger width
    along the vertical (+y_G up, so the wrist camera is above). The object's axis ends up
    ``axis_depth_m`` in front of the origin of G."""
    z_G = np.r_[np.asarray(approach_xy, float), 0]
    z_G /= np.linalg.norm(z_G)
    y_G = np.array([0, 0, 1.0])
    center = obj.card_corners_base.mean(0)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([np.cross(y_G, z_G), y_G, z_G])
    T[:3, 3] = np.r_[center[:2], TABLE_TOP_Z_M + height_m] - z_G * axis_depth_m
    return T


def card_motion(before: np.ndarray, after: np.ndarray) -> tuple[float, float, float]:
    """(translation, rotation about vertical, tilt) of a card from its 4 corners before and after."""
    translation = float(np.linalg.norm(after.mean(0)[:2] - before.mean(0)[:2]))
    a, b = before[1] - before[0], after[1] - after[0]
    rotation = abs(float(np.arctan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1])))
    tilt = float(max(0.0, (after[:, 2] - before[:, 2]).max()))
    return translation, rotation, tilt


def _T_gripper_obj(world: SimWorld, obj_index: int) -> np.ndarray:
    T_bg = world.arm_state().T_base_gripper.matrix()
    T_bo = world.ground_truth()[obj_index].T_base_obj
    return np.linalg.inv(T_bg) @ T_bo


def run_trial(world: SimWorld, T_base_gripper: np.ndarray | None = None, width_m: float | None = None,
              obj_index: int = 0, cfg: TrialConfig = TrialConfig(), seed: int | None = None) -> TrialResult:
    """Run sec. 8.3's trial on the world's current scene (reset it first) against object ``obj_index``.

    Raises CommandError, before anything moves, when the grasp, a waypoint or the opening cannot be reached.
    """
    wall0, sim0 = time.perf_counter(), world.time_s
    before = world.ground_truth()[obj_index]
    T_grasp = top_down_grasp(before, cfg) if T_base_gripper is None else world.check_pose(T_base_gripper)
    driver, stop = SimArmDriver(world), threading.Event()
    closed: dict[str, object] = {}

    def on_stage(stage: str, state: ArmState) -> None:
        if stage == "close":                      # right after closing (and settling): sec. 8.3.1 step 8
            closed.update(truth=world.ground_truth()[obj_index], width_m=state.gripper_width_m,
                          T_go=_T_gripper_obj(world, obj_index), lift_t0=state.stamp_s)
        elif stage == "lift":                     # the rest of the 3 s, counted from the start of the lift
            driver.hold(max(0.0, cfg.lift_total_s - (state.stamp_s - closed["lift_t0"])), stop)

    try:
        execute_grasp(driver, T_grasp, world.arm, stop, hold_s=0.0, opening_m=width_m, on_stage=on_stage)
        collision = False
    except (Unsafe, CallTimeout):                 # a real trial ends here: the grasp hit something
        collision = True
    after_close = closed.get("truth", world.ground_truth()[obj_index])
    translation, rotation, tilt = card_motion(before.card_corners_base, after_close.card_corners_base)
    width_closed = closed.get("width_m", world.arm_state().gripper_width_m)
    common = dict(object=before.name, class_name=before.class_name, seed=seed,
                  grasp_xyz_m=tuple(map(float, T_grasp[:3, 3])),
                  grasp_xyzw=tuple(map(float, Rotation.from_matrix(T_grasp[:3, :3]).as_quat())),
                  width_m=float(GRIPPER.stroke_m if width_m is None else width_m), translation_m=translation,
                  rotation_rad=rotation, tilt_m=tilt, width_after_close_m=float(width_closed), collision=collision)
    if collision:
        return TrialResult(**common, success=False, slip_m=0.0, turn_rad=0.0, observed_unstable=False,
                           observed_success=False, sim_s=world.time_s - sim0, wall_s=time.perf_counter() - wall0)

    lifted = world.ground_truth()[obj_index]
    rise = lifted.T_base_obj[2, 3] - before.T_base_obj[2, 3]
    success = bool(rise >= cfg.held_min_rise_m and world.touches_fingers(obj_index))
    T_go_0, T_go_1 = closed["T_go"], _T_gripper_obj(world, obj_index)
    # Slip: how far the object point that sat at the contact centre (d_c, sec. 6.1) has moved in the hand.
    p_G = np.array([0.0, 0.0, GRIPPER.contact_center_z_m, 1.0])
    slip = float(np.linalg.norm((T_go_1 @ np.linalg.solve(T_go_0, p_G))[:3] - p_G[:3]))
    turn = float(Rotation.from_matrix(T_go_0[:3, :3].T @ T_go_1[:3, :3]).magnitude())
    unstable = success and (slip > cfg.slip_limit_m or turn > cfg.turn_limit_rad)
    return TrialResult(**common, success=success, slip_m=slip, turn_rad=turn, observed_unstable=bool(unstable),
                       observed_success=bool(success and not unstable), sim_s=world.time_s - sim0,
                       wall_s=time.perf_counter() - wall0)


#: The named causes of a failed trial, in the order :func:`failure_reason` tests them.
COLLISION = "collision"                    # the execution stopped short: a protective stop or held off its target
CLOSED_ON_NOTHING = "closed_on_nothing"    # the fingers met each other: the object was not between them
DROPPED_IN_LIFT = "dropped_in_lift"        # closed on the object, but it was not held after the 3 s lift
SLIPPED_IN_HAND = "slipped_in_hand"        # held, but it slid in the hand by more than TrialConfig.slip_limit_m
TURNED_IN_HAND = "turned_in_hand"          # held, but it turned in the hand by more than TrialConfig.turn_limit_rad
FAILURE_REASONS = (COLLISION, CLOSED_ON_NOTHING, DROPPED_IN_LIFT, SLIPPED_IN_HAND, TURNED_IN_HAND)


def failure_reason(result: TrialResult, cfg: TrialConfig = TrialConfig(),
                   arm: ArmDescription = ArmDescription()) -> str | None:
    """Why a trial is not an observed success (one of FAILURE_REASONS), or None when it held steadily.

    A measured success that slipped or turned in the hand counts as a failure, as the dissertation's
    observed failures (Fig. 8.12) do; ``cfg`` and ``arm`` must be those the trial ran with.
    """
    if result.observed_success:
        return None
    if result.collision:
        return COLLISION
    if result.width_after_close_m <= arm.holding_min_width_m:
        return CLOSED_ON_NOTHING
    if not result.success:
        return DROPPED_IN_LIFT
    return SLIPPED_IN_HAND if result.slip_m > cfg.slip_limit_m else TURNED_IN_HAND


def pose_from_xyz_xyzw(values: Iterable[float]) -> np.ndarray:
    """4x4 from 'x y z qx qy qz qw' (the CLI's --grasp); CommandError if malformed."""
    v = np.asarray(list(values), dtype=np.float64)
    if v.shape != (7,) or not np.isfinite(v).all() or np.linalg.norm(v[3:]) < 1e-9:
        raise CommandError(f"a grasp is 7 finite numbers 'x y z qx qy qz qw' with a non-zero quaternion, got {v.tolist()}")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(v[3:]).as_matrix()
    T[:3, 3] = v[:3]
    return T


def trial_on_object(world: SimWorld, name: str, seed: int, T_base_gripper: np.ndarray | None = None,
                    width_m: float | None = None, cfg: TrialConfig = TrialConfig()) -> TrialResult:
    """Reset to one object at the table centre (its frame aligned with B) and run a trial."""
    world.reset(seed, [name], placement="center")
    return run_trial(world, T_base_gripper, width_m, cfg=cfg, seed=seed)


def run_batch(world: SimWorld, names: list[str], seeds: Iterable[int], out_dir: Path,
              cfg: TrialConfig = TrialConfig(), progress: bool = True) -> list[TrialResult]:
    """Default-grasp trials for every (object, seed), written to out_dir/trials.csv and trials.json."""
    from tqdm import tqdm

    jobs = [(n, s) for n in names for s in seeds]
    results = []
    for name, seed in tqdm(jobs, desc="trials", unit="trial", disable=not progress):
        results.append(trial_on_object(world, name, seed, cfg=cfg))
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = [asdict(r) for r in results]
    with open(out_dir / "trials.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else list(TrialResult.__dataclass_fields__))
        writer.writeheader()
        writer.writerows(rows)
    summary = summarize(results)
    (out_dir / "trials.json").write_text(json.dumps({"config": asdict(cfg), "arm": asdict(world.arm), "summary": summary, "trials": rows},
                                                    indent=2) + "\n")
    return results


def summarize(results: list[TrialResult]) -> dict[str, dict[str, float]]:
    """Per object: trials, measured and observed success rates, mean movements (as in Figs. 8.13 to 8.16)."""
    out = {}
    for name in sorted({r.object for r in results}):
        rs = [r for r in results if r.object == name]
        out[name] = {
            "trials": len(rs),
            "success_rate": float(np.mean([r.success for r in rs])),
            "observed_success_rate": float(np.mean([r.observed_success for r in rs])),
            "translation_mm_mean": float(np.mean([r.translation_m for r in rs]) * 1e3),
            "rotation_deg_mean": float(np.degrees(np.mean([r.rotation_rad for r in rs]))),
            "tilt_mm_mean": float(np.mean([r.tilt_m for r in rs]) * 1e3),
        }
    return out


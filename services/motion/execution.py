"""Grasp execution: from a grasp pose in the base frame to an object held in the air.

The sequence (sec. 7.1 and the trial protocol of sec. 8.3): open the gripper; rise to a transit
height and travel above the pre-grasp pose, so that no straight line sweeps through the scene; go
down to the pre-grasp pose 0.1 m back along the approach direction; approach slowly; close; lift
straight up; hold. Every step waits on the arm with a timeout and honours the stop event.
"""
from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from schemas.driver import ArmState
from schemas.errors import Stopped
from schemas.motion import StageTime
from services.motion.arm import ArmClient

#: Back-off of the pre-grasp pose along the approach direction (m) [diss. 7.2: "0.1 m away"; 8.3].
PREGRASP_DISTANCE_M = 0.1


@dataclass(frozen=True)
class ExecutionParams:
    pregrasp_distance_m: float = PREGRASP_DISTANCE_M
    transit_height_m: float = 0.25
    """[choice] travel height above the table between poses: clears every object of the library."""
    transit_speed_mps: float = 0.25
    """[choice] half the arm's limit: fast but gentle."""
    approach_speed_mps: float = 0.05
    """[choice] slow enough that a graze does not push the object away (the trial uses 0.1 m/s)."""
    lift_speed_mps: float = 0.1
    move_timeout_s: float = 20.0
    gripper_timeout_s: float = 6.0
    holding_min_width_m: float = 0.001
    """Fingers closed below this hold nothing (they met each other)."""


@dataclass
class Execution:
    holding: bool = False
    gripper_width_m: float = 0.0
    stages: list[StageTime] = field(default_factory=list)


def pregrasp_pose(T_base_grasp: np.ndarray, distance_m: float = PREGRASP_DISTANCE_M) -> np.ndarray:
    """The grasp pose moved back by ``distance_m`` along its approach axis (gripper z)."""
    T = np.array(T_base_grasp, dtype=float)
    T[:3, 3] -= distance_m * T[:3, 2]
    return T


def above(T_base: np.ndarray, height_m: float) -> np.ndarray:
    """The same orientation, raised (or lowered) to ``height_m`` in the base frame."""
    T = np.array(T_base, dtype=float)
    T[2, 3] = height_m
    return T


@contextmanager
def timed(stages: list[StageTime], name: str) -> Iterator[None]:
    """Append how long the ``with`` block took to ``stages``."""
    start = time.monotonic()
    try:
        yield
    finally:
        stages.append(StageTime(stage=name, seconds=time.monotonic() - start))


def execute_grasp(arm: ArmClient, T_base_grasp: np.ndarray, lift_m: float, hold_s: float, stop: threading.Event,
                  params: ExecutionParams = ExecutionParams()) -> Execution:
    """Carry out one grasp; raises the arm client's typed errors (stopped, unsafe, unavailable, timeout)."""
    T_pre = pregrasp_pose(T_base_grasp, params.pregrasp_distance_m)
    for T in (T_base_grasp, T_pre):
        arm.workspace.check(T)
    result = Execution()
    stage = lambda name: timed(result.stages, name)  # noqa: E731
    start: ArmState = arm.state()
    transit_z = max(params.transit_height_m, T_pre[2, 3], start.T_base_gripper.position_m[2])
    with stage("open"):
        arm.gripper("open", params.gripper_timeout_s, stop)
    with stage("transit"):
        T_up = above(start.T_base_gripper.matrix(), transit_z)
        arm.move_to(T_up, params.transit_speed_mps, params.move_timeout_s, stop)
        arm.move_to(above(T_pre, transit_z), params.transit_speed_mps, params.move_timeout_s, stop)
        arm.move_to(T_pre, params.transit_speed_mps, params.move_timeout_s, stop)
    with stage("approach"):
        arm.move_to(T_base_grasp, params.approach_speed_mps, params.move_timeout_s, stop)
    with stage("close"):
        closed = arm.gripper("close", params.gripper_timeout_s, stop)
    with stage("lift"):
        T_lift = np.array(T_base_grasp, dtype=float)
        T_lift[2, 3] += lift_m
        arm.move_to(T_lift, params.lift_speed_mps, params.move_timeout_s, stop)
    with stage("hold"):
        if stop.wait(hold_s):
            arm.stop()
            raise Stopped("stopped while holding the object up")
        final = arm.state()
    result.gripper_width_m = final.gripper_width_m
    result.holding = bool(closed.object_detected and final.gripper_width_m > params.holding_min_width_m)
    return result

"""Grasp execution: from a grasp pose in the base frame to an object held in the air.

The one sequence the robot runs and the simulated trial measures (sec. 7.1, the trial protocol of
sec. 8.3.1): open the gripper; rise to the transit height and travel above the pre-grasp pose, so
that no straight line sweeps through the scene; go down to the pre-grasp pose, the arm's
pre-grasp distance back along the approach direction; approach slowly; close and let the contacts
settle; lift straight up; hold. Every waypoint is checked with the driver before anything moves;
every step waits on the arm with a timeout and honours the stop event.

It is written against :class:`ArmDriver`: the motion service's ``ArmClient`` (over Zenoh) and the
simulated world's in-process adapter (``services/sim/driver.py``) both satisfy it.
"""
from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable, ContextManager, Iterator, Literal, Protocol

import numpy as np

from schemas.driver import ArmState
from schemas.motion import StageTime
from services.core.arm import ArmDescription

#: The stages, in order; ``on_stage`` is called with each name when that stage has finished.
STAGES = ("open", "transit", "approach", "close", "lift", "hold")


class ArmDriver(Protocol):
    """What grasp execution needs of an arm. Waiting calls raise ``schemas.errors`` types: Stopped
    (the stop event was set), Unsafe (a protective stop), CallTimeout, Unavailable (the driver is
    gone); a driver brakes the arm before it raises."""

    def check_pose(self, T_base_gripper: np.ndarray) -> None:
        """Raise the driver's refusal (``Unsafe`` over the wire, ``CommandError`` in the simulated
        world) if the gripper may not go to this pose; nothing moves."""

    def state(self) -> ArmState:
        """The arm and gripper now."""

    def move_to(self, T_base_gripper: np.ndarray, speed_mps: float, timeout_s: float,
                stop: threading.Event) -> ArmState:
        """Move G in a straight line and wait until the pose is reached and the arm is still."""

    def gripper(self, action: Literal["open", "close", "width"], timeout_s: float, stop: threading.Event,
                width_m: float | None = None, force_n: float | None = None) -> ArmState:
        """Open, close or go to ``width_m``, and wait until the fingers have stopped."""

    def hold(self, seconds: float, stop: threading.Event) -> ArmState:
        """Keep still for ``seconds``, watching the arm."""

    def stop(self) -> None:
        """Brake now."""


@dataclass
class Execution:
    """What became of one grasp execution."""

    holding: bool = False
    """The fingers stopped on something and were still apart after the hold."""
    gripper_width_m: float = 0.0
    stages: list[StageTime] = field(default_factory=list)


@dataclass(frozen=True)
class Plan:
    """The waypoints of one execution (T_base_gripper, 4x4), in the order they are visited."""

    T_up: np.ndarray        # the start pose raised to the transit height
    T_over: np.ndarray      # above the pre-grasp pose, at the transit height
    T_pregrasp: np.ndarray
    T_grasp: np.ndarray
    T_lift: np.ndarray

    def poses(self) -> tuple[np.ndarray, ...]:
        return self.T_up, self.T_over, self.T_pregrasp, self.T_grasp, self.T_lift


def pregrasp_pose(T_base_grasp: np.ndarray, distance_m: float) -> np.ndarray:
    """The grasp pose moved back by ``distance_m`` along its approach axis (gripper z)."""
    T = np.array(T_base_grasp, dtype=float)
    T[:3, 3] -= distance_m * T[:3, 2]
    return T


def at_height(T_base: np.ndarray, z_m: float) -> np.ndarray:
    """The same pose with its origin moved to ``z_m`` in the base frame."""
    T = np.array(T_base, dtype=float)
    T[2, 3] = z_m
    return T


def plan(T_base_start: np.ndarray, T_base_grasp: np.ndarray, arm: ArmDescription, lift_m: float) -> Plan:
    """The waypoints from the start pose to the lifted grasp; the transit never goes below the
    start or the pre-grasp pose."""
    T_pre = pregrasp_pose(T_base_grasp, arm.pregrasp_distance_m)
    transit_z = max(arm.transit_height_m, T_pre[2, 3], float(T_base_start[2, 3]))
    T_lift = np.array(T_base_grasp, dtype=float)
    T_lift[2, 3] += lift_m
    return Plan(at_height(T_base_start, transit_z), at_height(T_pre, transit_z), T_pre,
                np.array(T_base_grasp, dtype=float), T_lift)


def stage_timer(result: Execution, after: Callable[[str], None] = lambda name: None) -> Callable[[str], ContextManager[None]]:
    """``with stage(name):`` appends the block's StageTime to ``result.stages`` (its start counted
    from this call), then calls ``after(name)``."""
    begin = time.monotonic()

    @contextmanager
    def stage(name: str) -> Iterator[None]:
        t0 = time.monotonic()
        yield
        result.stages.append(StageTime(stage=name, seconds=time.monotonic() - t0, start_s=t0 - begin))
        after(name)

    return stage


def execute_grasp(driver: ArmDriver, T_base_grasp: np.ndarray, arm: ArmDescription, stop: threading.Event, *,
                  lift_m: float | None = None, hold_s: float = 0.0, opening_m: float | None = None,
                  on_stage: Callable[[str, ArmState], None] | None = None) -> Execution:
    """Carry out one grasp (the module docstring); raises the driver's typed errors.

    ``lift_m``: how far to lift (None: the arm's lift height); ``hold_s``: how long to hold the
    object up after the lift; ``opening_m``: the pre-grasp opening (None: fully open);
    ``on_stage(name, state)`` runs after each of :data:`STAGES`, for measurements between them.
    """
    lift = arm.lift_height_m if lift_m is None else lift_m
    start = driver.state()
    path = plan(start.T_base_gripper.matrix(), T_base_grasp, arm, lift)
    for T in path.poses():
        driver.check_pose(T)
    result = Execution()
    stage = stage_timer(result, lambda name: on_stage(name, driver.state()) if on_stage is not None else None)
    with stage("open"):
        if opening_m is None:
            driver.gripper("open", arm.gripper_timeout_s, stop)
        else:
            driver.gripper("width", arm.gripper_timeout_s, stop, width_m=opening_m)
    with stage("transit"):
        for T in (path.T_up, path.T_over, path.T_pregrasp):
            driver.move_to(T, arm.transit_speed_mps, arm.move_timeout_s, stop)
    with stage("approach"):
        driver.move_to(path.T_grasp, arm.approach_speed_mps, arm.move_timeout_s, stop)
    with stage("close"):
        closed = driver.gripper("close", arm.gripper_timeout_s, stop)
        driver.hold(arm.close_settle_s, stop)
    with stage("lift"):
        driver.move_to(path.T_lift, arm.lift_speed_mps, arm.move_timeout_s, stop)
    with stage("hold"):
        final = driver.hold(hold_s, stop)
    result.gripper_width_m = final.gripper_width_m
    result.holding = bool(closed.object_detected and final.gripper_width_m > arm.holding_min_width_m)
    return result


#: The stages of putting an object back down, in order (``release_grasp``).
RELEASE_STAGES = ("transit", "lower", "open", "retreat")


@dataclass(frozen=True)
class ReleasePlan:
    """The waypoints of putting a held object back where ``T_grasp`` picked it (T_base_gripper)."""

    T_up: np.ndarray        # the start pose raised to the transit height
    T_over: np.ndarray      # above the lifted grasp pose, at the transit height
    T_lift: np.ndarray      # the grasp pose raised by the lift height: where the pick left the object
    T_grasp: np.ndarray
    T_pregrasp: np.ndarray  # back along the approach: where the gripper retreats to

    def poses(self) -> tuple[np.ndarray, ...]:
        return self.T_up, self.T_over, self.T_lift, self.T_grasp, self.T_pregrasp


def release_plan(T_base_start: np.ndarray, T_base_grasp: np.ndarray, arm: ArmDescription) -> ReleasePlan:
    """The way back down: the object hangs under the gripper, so it comes down along the line it
    was lifted on (straight down onto the grasp pose), never sideways near the table."""
    T_grasp = np.array(T_base_grasp, dtype=float)
    T_lift = T_grasp.copy()
    T_lift[2, 3] += arm.lift_height_m
    transit_z = max(arm.transit_height_m, float(T_lift[2, 3]), float(T_base_start[2, 3]))
    return ReleasePlan(at_height(T_base_start, transit_z), at_height(T_lift, transit_z), T_lift, T_grasp,
                       pregrasp_pose(T_grasp, arm.pregrasp_distance_m))


def release_grasp(driver: ArmDriver, T_base_grasp: np.ndarray, arm: ArmDescription, stop: threading.Event) -> Execution:
    """Put the object held by the grasp ``T_base_grasp`` back where it was picked: rise to the transit
    height, travel over the grasp, go down to the lifted pose and slowly (the lift speed) onto the
    grasp pose, open, and retreat along the approach to the pre-grasp pose. Every waypoint is checked
    before anything moves; every wait has its timeout and honours ``stop``. ``holding`` of the result:
    the fingers still report an object after opening (they should not)."""
    path = release_plan(driver.state().T_base_gripper.matrix(), T_base_grasp, arm)
    for T in path.poses():
        driver.check_pose(T)
    result = Execution()
    stage = stage_timer(result)
    with stage("transit"):
        for T in (path.T_up, path.T_over, path.T_lift):
            driver.move_to(T, arm.transit_speed_mps, arm.move_timeout_s, stop)
    with stage("lower"):
        driver.move_to(path.T_grasp, arm.lift_speed_mps, arm.move_timeout_s, stop)
    with stage("open"):
        opened = driver.gripper("open", arm.gripper_timeout_s, stop)
        driver.hold(arm.close_settle_s, stop)   # the object settles on the table before the fingers leave
    with stage("retreat"):
        final = driver.move_to(path.T_pregrasp, arm.approach_speed_mps, arm.move_timeout_s, stop)
    result.gripper_width_m = final.gripper_width_m
    result.holding = bool(opened.object_detected and final.object_detected)
    return result

"""The simulated world as an :class:`~services.core.execution.ArmDriver`, in process.

What the motion service's ``ArmClient`` does over Zenoh, this does with method calls: it commands
the world and, instead of waiting on a state stream, steps the physics until the arm gets there.
Waits and timeouts are in simulated time. A command the world refuses raises its
:class:`~services.sim.world.CommandError` before anything moves; the waits raise the same typed
errors as ``ArmClient`` (a protective stop ``Unsafe``, a timeout ``CallTimeout``, a stop request
``Stopped``), braking the arm first. So the sim trial runs the very grasp execution
the robot runs.
"""
from __future__ import annotations

import threading
from typing import Callable, Literal

import numpy as np

from schemas.driver import ArmState
from schemas.errors import CallTimeout, Stopped, Unsafe
from services.core.arm import at_pose
from services.sim.world import CommandError, SimWorld

#: Simulated time between two looks at the stop event while the arm moves, and between two looks
#: at the arm once it is still (s): a 100 Hz state.
POLL_S = 0.01


class SimArmDriver:
    """Drives ``world``'s arm and gripper; the world's own arm description sets the tolerances."""

    def __init__(self, world: SimWorld, poll_s: float = POLL_S) -> None:
        if not poll_s > 0:
            raise ValueError(f"poll_s must be > 0, got {poll_s!r}")
        self.world = world
        self.poll_s = poll_s

    def check_pose(self, T_base_gripper: np.ndarray) -> None:
        """CommandError (a ValueError) if the world refuses the pose; nothing moves."""
        self.world.check_pose(T_base_gripper)

    def state(self) -> ArmState:
        return self.world.arm_state()

    def move_to(self, T_base_gripper: np.ndarray, speed_mps: float, timeout_s: float,
                stop: threading.Event) -> ArmState:
        self.world.move_to(T_base_gripper, speed_mps)
        return self._wait(lambda s: at_pose(s, T_base_gripper, self.world.arm), timeout_s, stop, "reach the pose",
                          give_up=lambda s: s.protective_stop)

    def gripper(self, action: Literal["open", "close", "width"], timeout_s: float, stop: threading.Event,
                width_m: float | None = None, force_n: float | None = None) -> ArmState:
        if action == "width" and width_m is None:
            raise CommandError("gripper action 'width' needs width_m")
        self.world.gripper(width_m if action == "width" else action, force_n)
        return self._wait(lambda s: not s.gripper_moving, timeout_s, stop, f"{action} the gripper")

    def hold(self, seconds: float, stop: threading.Event) -> ArmState:
        world = self.world
        end = world.time_s + seconds
        while end - world.time_s > world.timestep_s / 2:
            if stop.is_set():
                world.stop()
                raise Stopped("stopped while holding still")
            world.step(min(self.poll_s, end - world.time_s))
        return world.arm_state()

    def stop(self) -> None:
        self.world.stop()

    def _wait(self, done: Callable[[ArmState], bool], timeout_s: float, stop: threading.Event, what: str, *,
              give_up: Callable[[ArmState], bool] = lambda s: False) -> ArmState:
        """Step the world until ``done(state)``; brake and raise on a stop request, a protective
        stop (``give_up``) or ``timeout_s`` of simulated time."""
        world = self.world
        deadline = world.time_s + timeout_s
        while True:
            # Step while the arm or the fingers move (the world knows without building a state).
            if not world.run_until_idle(self.poll_s) and not stop.is_set() and world.time_s < deadline:
                continue
            state = world.arm_state()
            if done(state):
                return state
            if stop.is_set():
                problem = Stopped(f"stopped before the arm could {what}")
            elif give_up(state):
                problem = Unsafe(f"the arm hit something on its way to {what} and stopped")
            elif state.stamp_s >= deadline:
                problem = CallTimeout(f"the arm did not {what} within {timeout_s:g} s")
            else:
                world.step(self.poll_s)           # still, but not there yet (the wrist settling on its weld)
                continue
            world.stop()
            raise problem

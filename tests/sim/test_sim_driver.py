"""The simulated world as an arm driver in process: it steps the physics while it waits."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from schemas.errors import CallTimeout, Unsafe
from services.sim.driver import SimArmDriver
from services.sim.world import CommandError, SimWorld, T_home


@pytest.fixture(scope="module")
def world():
    with SimWorld() as w:
        yield w


def test_move_waits_in_simulated_time_until_the_pose_is_reached(world):
    world.reset(0, [])
    driver, T = SimArmDriver(world), T_home()
    T[:3, 3] += (0.0, 0.1, -0.05)
    t0 = world.time_s
    state = driver.move_to(T, 0.2, 5.0, threading.Event())
    assert not state.moving and np.linalg.norm(state.T_base_gripper.position_m - T[:3, 3]) < world.arm.reached_tolerance_m
    assert world.time_s - t0 > np.linalg.norm([0.1, 0.05]) / 0.2       # it took the time the move takes
    assert driver.hold(0.5, threading.Event()).stamp_s >= t0 + 0.5


def test_a_wait_that_runs_out_brakes_the_arm(world):
    world.reset(0, [])
    driver, T = SimArmDriver(world), T_home()
    T[:3, 3] += (0.0, 0.3, 0.0)
    with pytest.raises(CallTimeout):
        driver.move_to(T, 0.1, 0.2, threading.Event())
    assert world.arm_state().mode == "idle"


def test_refusals_are_the_worlds_and_nothing_moves(world):
    world.reset(0, [])
    driver, far = SimArmDriver(world), T_home()
    far[:3, 3] = (2.0, 0.0, 0.3)
    before = world.arm_state()
    for refused in (lambda: driver.check_pose(far), lambda: driver.move_to(far, 0.1, 1.0, threading.Event()),
                    lambda: driver.gripper("width", 1.0, threading.Event()),
                    lambda: driver.gripper("width", 1.0, threading.Event(), width_m=0.5)):
        with pytest.raises(CommandError):
            refused()
    after = world.arm_state()
    assert after.T_base_gripper_cmd == before.T_base_gripper_cmd and after.gripper_width_cmd_m == before.gripper_width_cmd_m
    assert not issubclass(CommandError, Unsafe)       # in process the world's own error; over the wire, unsafe

"""The motion service over a real router, driving the simulated world: execute, view, stop, safety."""
from __future__ import annotations

import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from schemas import keys
from schemas.driver import ArmState
from schemas.errors import ErrorCode, RemoteError
from schemas.geometry import FRAME_BASE, FRAME_GRIPPER, Pose
from schemas.grasp import Grasp
from schemas.motion import ExecuteReply, ExecuteRequest, MotionStopReply, MotionStopRequest, ViewRequest
from schemas.sim import GroundTruth, GroundTruthRequest, SimReset, SimScene
from services.common.client import call
from services.motion.wiring import MotionConfig
from services.sim.trial import top_down_grasp


def reset_centered(sim, name: str) -> np.ndarray:
    """A scene with one object at the table centre; returns the default top-down grasp over it."""
    call(sim, keys.SIM_RESET.key("demo"), SimReset(seed=1, objects=[name], placement="center"), SimScene, 30)
    truth = call(sim, keys.SIM_GROUND_TRUTH.key("demo"), GroundTruthRequest(), GroundTruth, 10).objects[0]
    return top_down_grasp(SimpleNamespace(card_corners_base=truth.card_corners_base, bounds_base=truth.bounds_base))


def grasp_message(T: np.ndarray) -> Grasp:
    return Grasp(pose=Pose.from_matrix(T, FRAME_BASE, FRAME_GRIPPER), width_m=0.08, score=1.0)


def object_height(sim) -> float:
    return call(sim, keys.SIM_GROUND_TRUTH.key("demo"), GroundTruthRequest(), GroundTruth, 10).objects[0].T_base_obj.position_m[2]


def test_execute_picks_up_a_box(motion, sim):
    T = reset_centered(sim, "box_small")
    z_before = object_height(sim)
    reply = call(sim, keys.MOTION_EXECUTE.key("demo"), ExecuteRequest(grasp=grasp_message(T), lift_m=0.08, hold_s=0.5),
                 ExecuteReply, 60)
    assert reply.holding and reply.gripper_width_m > 0.01
    assert [s.stage for s in reply.stages] == ["open", "transit", "approach", "close", "lift", "hold"]
    assert object_height(sim) - z_before > 0.06  # it is up in the air, in the hand


def test_view_pose_and_bad_index(motion, sim):
    state = call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=1), ArmState, 60)
    assert np.allclose(state.T_base_gripper.position_m, MotionConfig().view_poses[1].position_m, atol=0.004)
    with pytest.raises(RemoteError) as err:
        call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=5), ArmState, 10)
    assert err.value.code == ErrorCode.BAD_REQUEST


def test_unsafe_grasp_is_refused_before_moving(motion, sim):
    before = call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=0), ArmState, 60)
    T = np.eye(4)
    T[:3, 3] = (1.5, 0.0, 0.2)
    with pytest.raises(RemoteError) as err:
        call(sim, keys.MOTION_EXECUTE.key("demo"), ExecuteRequest(grasp=grasp_message(T)), ExecuteReply, 10)
    assert err.value.code == ErrorCode.UNSAFE
    after = call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=0), ArmState, 60)
    assert np.allclose(before.T_base_gripper.position_m, after.T_base_gripper.position_m, atol=1e-3)


def test_a_grasp_below_the_table_is_refused_before_any_motion(motion, sim):
    """Issue 14: a top-down grasp at z = 0 once drove the arm 0.47 m to the pre-grasp first; every
    waypoint is now checked (workspace, table) before the first command goes to the arm."""
    from tests.sim.test_sim_service import StateLog

    call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=0), ArmState, 60)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])   # approach straight down
    T[:3, 3] = (0.5, 0.0, 0.0)
    log = StateLog(sim)
    try:
        log.wait_until(lambda s: True, 5)
        with pytest.raises(RemoteError) as err:
            call(sim, keys.MOTION_EXECUTE.key("demo"), ExecuteRequest(grasp=grasp_message(T)), ExecuteReply, 10)
        n = len(log.states)
        log.wait_until(lambda s: len(log.states) > n + 5, 5)   # states from after the refusal too
        states = list(log.states)
    finally:
        log.close()
    assert err.value.code == ErrorCode.UNSAFE and "below the table" in err.value.message
    start = np.array(states[0].T_base_gripper.position_m)
    travel = max(np.linalg.norm(np.array(s.T_base_gripper.position_m) - start) for s in states)
    assert travel < 1e-3 and not any(s.moving for s in states), f"the arm moved {travel:.4f} m"


def test_stop_cuts_an_execution_short(motion, sim):
    T = reset_centered(sim, "box_long")
    call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=0), ArmState, 60)
    outcome: dict = {}

    def execute():
        try:
            outcome["reply"] = call(sim, keys.MOTION_EXECUTE.key("demo"), ExecuteRequest(grasp=grasp_message(T)),
                                    ExecuteReply, 60)
        except RemoteError as exc:
            outcome["error"] = exc

    worker = threading.Thread(target=execute)
    worker.start()
    time.sleep(1.0)  # it is on its way
    stopped = call(sim, keys.MOTION_STOP.key("demo"), MotionStopRequest(), MotionStopReply, 5)
    worker.join(10)
    assert stopped.interrupted == ["execute"]
    assert outcome["error"].code == ErrorCode.STOPPED
    # and a busy arm refuses a second operation while one runs: not the case now, so a view works
    call(sim, keys.MOTION_VIEW.key("demo"), ViewRequest(index=0), ArmState, 60)

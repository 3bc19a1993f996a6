"""One grasp execution: the motion service over Zenoh and the sim trial in process issue the same
waypoints, speeds and gripper commands; the sequence's stages, hooks and safety."""
from __future__ import annotations

import threading
import time
from types import SimpleNamespace
from typing import Iterator

import numpy as np
import pytest
import zenoh

from schemas import keys
from schemas.driver import ArmCommand, GripperCommand, MoveTo, Stop, Velocity
from schemas.errors import Unavailable
from schemas.geometry import FRAME_BASE, FRAME_GRIPPER, Pose
from schemas.grasp import Grasp
from schemas.motion import ExecuteReply, ExecuteRequest
from schemas.sim import GroundTruth, GroundTruthRequest, SimReset, SimScene
from services.common.client import call
from services.common.config import client_of
from services.common.router import locators, open_router
from services.common.service import Service
from services.core.arm import ArmDescription
from services.core.execution import STAGES, execute_grasp, plan
from services.motion.arm import ArmClient
from services.motion.wiring import MotionConfig, build
from services.sim.driver import SimArmDriver
from services.sim.serve import SimConfig, SimDriver, serving
from services.sim.trial import TrialConfig, run_trial, top_down_grasp
from services.sim.world import SimWorld
from tests.conftest import wait_for_token

SCENE = dict(seed=1, objects=["box_small"], placement="center")
LIFT_TOTAL_S = 1.6    # shorter than the trial's 3 s (the Zenoh side runs in real time): 0.5 s after the lift


class RecordingWorld:
    """A test double that records the arm and gripper commands given to a SimWorld and forwards
    everything to it unchanged."""

    def __init__(self, world: SimWorld) -> None:
        self._world = world
        self.log: list[tuple] = []

    def __getattr__(self, name: str):
        return getattr(self._world, name)

    def move_to(self, T, speed_mps=None):
        self.log.append(("move_to", np.array(T, dtype=float), speed_mps))
        return self._world.move_to(T, speed_mps)

    def gripper(self, command, force_n=None):
        self.log.append(("gripper", command, force_n))
        return self._world.gripper(command, force_n)

    def set_velocity(self, twist_base, deadman_s):
        self.log.append(("set_velocity", tuple(twist_base), deadman_s))
        return self._world.set_velocity(twist_base, deadman_s)

    def stop(self):
        self.log.append(("stop",))
        return self._world.stop()


def as_world_call(command) -> tuple:
    """An ArmCommand's payload as the SimWorld call the sim driver makes of it."""
    if isinstance(command, MoveTo):
        return "move_to", command.pose.matrix(), command.speed_mps
    if isinstance(command, GripperCommand):
        return "gripper", SimDriver._gripper_target(command), command.force_n
    if isinstance(command, Velocity):
        return "set_velocity", command.twist_base, command.deadman_s
    assert isinstance(command, Stop)
    return ("stop",)


def assert_same_commands(a: list[tuple], b: list[tuple]) -> None:
    assert [c[0] for c in a] == [c[0] for c in b]
    for x, y in zip(a, b):
        if x[0] == "move_to":
            # The start pose is the measured one: the two worlds agree to well under a millimetre.
            np.testing.assert_allclose(x[1], y[1], atol=1e-4)
            assert x[2] == y[2]
        else:
            assert x == y


@pytest.fixture
def served_sim() -> Iterator[tuple[str, list]]:
    """The simulated world served in this process over a real router; every ArmCommand it
    receives is recorded (then handled as always)."""
    with open_router(listen=["tcp/127.0.0.1:0"]) as router:
        endpoint = locators(router)[0]
        driver = SimDriver(SimConfig(camera_fps=0, objects=["box_small"]))
        received: list = []
        handle = driver.command

        def command(request: ArmCommand):
            received.append(request.command)
            return handle(request)

        driver.command = command
        with serving(driver, client_of(endpoint)):
            yield endpoint, received, driver


def test_motion_service_and_sim_trial_issue_the_same_commands(served_sim):
    endpoint, received, _ = served_sim
    arm = ArmDescription()

    # In process: the sim trial on the scene.
    world = SimWorld()
    (box,) = world.reset(**SCENE)
    recording = RecordingWorld(world)
    trial = run_trial(recording, top_down_grasp(box), cfg=TrialConfig(lift_total_s=LIFT_TOTAL_S))
    assert trial.success and not trial.collision

    # Over Zenoh: the motion service on the same scene, asked for the same grasp.
    motion = Service("motion", MotionConfig(), client_of(endpoint))
    build(motion)
    with motion, zenoh.open(client_of(endpoint)) as session:
        wait_for_token(session, keys.alive_key("demo", "arm"), present=True, timeout_s=20)
        call(session, keys.SIM_RESET.key("demo"), SimReset(**SCENE), SimScene, 30)
        truth = call(session, keys.SIM_GROUND_TRUTH.key("demo"), GroundTruthRequest(), GroundTruth, 10).objects[0]
        T_grasp = top_down_grasp(SimpleNamespace(card_corners_base=truth.card_corners_base, bounds_base=truth.bounds_base))
        np.testing.assert_allclose(T_grasp, top_down_grasp(box), atol=1e-6)
        received.clear()
        grasp = Grasp(pose=Pose.from_matrix(T_grasp, FRAME_BASE, FRAME_GRIPPER), width_m=0.08, score=1.0)
        reply = call(session, keys.MOTION_EXECUTE.key("demo"),
                     ExecuteRequest(grasp=grasp, lift_m=arm.lift_height_m, hold_s=0.5), ExecuteReply, 60)
        during = list(received)                 # (closing the motion service brakes the arm: one more stop)
    assert reply.holding
    assert [s.stage for s in reply.stages] == list(STAGES)

    # Every operation of the motion service begins by braking the arm (ArmClient.begin_operation:
    # the state it continues from); then the commands are the trial's.
    assert isinstance(during[0], Stop)
    wire = [as_world_call(c) for c in during[1:]]
    assert_same_commands(wire, recording.log)
    # And they are the sequence's: open, up, over, down to the pre-grasp, approach, close, lift.
    path = plan(world.arm_state().T_base_gripper.matrix(), T_grasp, arm, arm.lift_height_m)
    assert [c[0] if c[0] != "gripper" else c[1] for c in wire] == [
        "open", "move_to", "move_to", "move_to", "move_to", "close", "move_to"]
    moves = [c for c in wire if c[0] == "move_to"]
    assert [c[2] for c in moves] == [arm.transit_speed_mps] * 3 + [arm.approach_speed_mps, arm.lift_speed_mps]
    for (_, T, _), T_plan in zip(moves[2:], (path.T_pregrasp, path.T_grasp, path.T_lift)):
        np.testing.assert_allclose(T, T_plan, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(path.T_pregrasp[:3, 3] - T_grasp[:3, 3]), arm.pregrasp_distance_m)


def test_stages_hooks_and_the_settings_of_the_arm():
    arm = ArmDescription(approach_speed_mps=0.08, pregrasp_distance_m=0.06, lift_height_m=0.05)
    world = SimWorld(arm=arm)
    (box,) = world.reset(**SCENE)
    recording = RecordingWorld(world)
    seen: list[tuple[str, float]] = []
    result = execute_grasp(SimArmDriver(recording), top_down_grasp(box), arm, threading.Event(), hold_s=0.2,
                           on_stage=lambda name, state: seen.append((name, state.gripper_width_m)))
    assert result.holding and [name for name, _ in seen] == list(STAGES)
    assert dict(seen)["close"] < 0.06 < dict(seen)["open"]          # the box is 50-60 mm across its narrow side
    moves = [c for c in recording.log if c[0] == "move_to"]
    assert moves[3][2] == 0.08                                        # the approach, at this arm's speed
    assert moves[2][1][2, 3] - moves[3][1][2, 3] == pytest.approx(0.06)   # top-down: the pre-grasp is 6 cm up
    assert moves[4][1][2, 3] - moves[3][1][2, 3] == pytest.approx(0.05)


def test_a_stop_request_brakes_the_sim_arm_and_raises():
    from schemas.errors import Stopped

    world = SimWorld()
    (box,) = world.reset(**SCENE)
    stop = threading.Event()

    def stop_during(name, state):
        if name == "transit":
            stop.set()

    with pytest.raises(Stopped):
        execute_grasp(SimArmDriver(world), top_down_grasp(box), world.arm, stop, on_stage=stop_during)
    assert world.arm_state().mode == "idle"


def test_silence_of_the_arm_state_stream_ends_a_wait_within_the_setting(served_sim):
    endpoint, _, driver = served_sim
    with zenoh.open(client_of(endpoint)) as session:
        arm = ArmClient(session, "demo", ArmDescription(), state_silence_s=0.3)
        try:
            arm.state(timeout_s=10)
            driver.shutdown()                       # the physics thread ends: no more arm/state
            start = time.monotonic()
            with pytest.raises(Unavailable, match="state stopped arriving"):
                arm.hold(5.0, threading.Event())
            assert 0.25 < time.monotonic() - start < 2.0
        finally:
            arm.close()

"""The simulated world over a real router: the keys a real driver offers, typed errors, safety."""
from __future__ import annotations

import os
import signal
import subprocess
import sys

import msgpack
import numpy as np
import pytest
import zenoh

from schemas import codec, keys
from schemas.driver import ArmCommand, ArmCommandReply, ArmState, CaptureRequest, GripperCommand, MoveTo, RGBDBurst, Stop, Velocity
from schemas.errors import ErrorCode, ErrorReply, RemoteError
from schemas.geometry import Pose
from schemas.sim import GroundTruth, GroundTruthRequest, SimReset, SimScene
from services.common.client import call
from services.common.config import client_of
from services.common.topic import TopicLog
from services.core.frames import RGBD
from services.sim.camera import D435_COLOR_640x480
from tests.conftest import REPO, wait_for_token

DOWN = (1.0, 0.0, 0.0, 0.0)  # gripper z (approach) pointing down: 180 deg about x


def command(session, cmd) -> ArmState:
    return call(session, keys.ARM_COMMAND.key("demo"), ArmCommand(command=cmd), ArmCommandReply, 10).state


def position(state: ArmState) -> np.ndarray:
    return np.array(state.T_base_gripper.position_m)


def pose(x, y, z) -> Pose:
    return Pose(parent="base", child="gripper", position_m=(x, y, z), orientation_xyzw=DOWN)


def test_arm_state_streams_at_100_hz_in_sim_time(sim):
    log = TopicLog(sim, keys.ARM_STATE, "demo")
    try:
        log.wait_count(60, 20)
    finally:
        log.close()
    stamps = np.array([s.stamp_s for s in log.items])
    # One state per 10 ms of simulated time; on a busy machine the loop may run late and step
    # more at once (a state only goes out when the clock has advanced): at least half the rate.
    assert np.all(np.diff(stamps) > 0)
    assert np.median(np.diff(stamps)) <= 0.0205


def test_capture_returns_a_burst(sim):
    burst = call(sim, keys.camera_capture().key("demo"), CaptureRequest(n_frames=3), RGBDBurst, 30)
    assert len(burst.frames) == 3
    stamps = [f.stamp_s for f in burst.frames]
    assert stamps == sorted(stamps) and stamps[2] - stamps[0] == pytest.approx(2 / 30, abs=0.005)
    frame = burst.frames[0]
    assert frame.color_rgb.shape == (480, 640, 3) and frame.depth_m.shape == (480, 640)
    assert RGBD.from_message(frame).intrinsics == D435_COLOR_640x480 and frame.camera == "hand"
    valid = frame.depth_m[frame.depth_m > 0]
    assert valid.size > 0.5 * frame.depth_m.size and 0.1 < np.median(valid) < 1.0


def test_move_to_reaches_the_pose(sim):
    log = TopicLog(sim, keys.ARM_STATE, "demo")
    try:
        command(sim, MoveTo(pose=pose(0.45, 0.05, 0.30), speed_mps=0.3))
        reached = log.wait_until(lambda s: np.linalg.norm(position(s) - [0.45, 0.05, 0.30]) < 0.003 and not s.moving, 20)
        assert reached.mode == "idle"
    finally:
        log.close()


@pytest.mark.parametrize("bad, code", [
    ({"kind": "move_to", "pose": {"parent": "base", "child": "gripper", "position_m": [2.0, 0, 0.3],
                                  "orientation_xyzw": list(DOWN)}}, ErrorCode.UNSAFE),
    ({"kind": "move_to", "pose": {"parent": "base", "child": "gripper", "position_m": [0.5, 0, float("nan")],
                                  "orientation_xyzw": list(DOWN)}}, ErrorCode.BAD_REQUEST),
    ({"kind": "move_to", "pose": {"parent": "base", "child": "camera_optical", "position_m": [0.5, 0, 0.3],
                                  "orientation_xyzw": list(DOWN)}}, ErrorCode.BAD_REQUEST),
    ({"kind": "move_to", "pose": {"parent": "base", "child": "gripper", "position_m": [0.5, 0, 0.3],
                                  "orientation_xyzw": list(DOWN)}, "speed_mps": 5.0}, ErrorCode.UNSAFE),
    ({"kind": "gripper", "action": "width", "width_m": 0.2}, ErrorCode.UNSAFE),
    ({"kind": "gripper", "action": "width"}, ErrorCode.BAD_REQUEST),
    ({"kind": "velocity", "twist_base": [0, 0, 0.1, 0, 0, 0], "deadman_s": 30.0}, ErrorCode.UNSAFE),
    ({"kind": "teleport"}, ErrorCode.BAD_REQUEST),
])
def test_bad_commands_are_refused_and_nothing_moves(sim, bad, code):
    command(sim, Stop())
    before = TopicLog(sim, keys.ARM_STATE, "demo")
    try:
        start = before.wait_until(lambda s: not s.moving, 10)
        payload = msgpack.packb({"schema": "hitl.ArmCommand", "version": 1, "body": {"command": bad}}, use_bin_type=True)
        reply = list(sim.get(keys.ARM_COMMAND.key("demo"), payload=payload, timeout=10))[0]
        assert reply.err is not None
        assert RemoteError(codec.decode(reply.err.payload.to_bytes(), ErrorReply)).code == code
        before.wait_count(len(before.items) + 30, 5)    # 0.3 s of the 100 Hz stream after the refusal
        after = before.items[-1]
        assert not after.moving and np.linalg.norm(position(after) - position(start)) < 1e-3
    finally:
        before.close()


def test_velocity_stops_when_its_deadman_runs_out(sim):
    log = TopicLog(sim, keys.ARM_STATE, "demo")
    try:
        command(sim, MoveTo(pose=pose(0.5, 0.0, 0.30), speed_mps=0.3))
        log.wait_until(lambda s: not s.moving, 20)
        command(sim, Velocity(twist_base=(0.0, 0.0, 0.05, 0, 0, 0), deadman_s=0.2))
        moving = log.wait_until(lambda s: s.mode == "velocity", 5)
        stopped = log.wait_until(lambda s: s.mode == "idle" and not s.moving, 5)
        assert stopped.stamp_s - moving.stamp_s < 0.2 + 0.3  # deadman, then braking at the limits
        assert position(stopped)[2] - 0.30 < 0.05 * 0.5  # it did not keep rising
    finally:
        log.close()


def test_arm_stops_when_its_commander_dies(sim, sim_endpoint):
    proc = subprocess.Popen([sys.executable, "-m", "services.motion", "-e", sim_endpoint], cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log = TopicLog(sim, keys.ARM_STATE, "demo")
    try:
        wait_for_token(sim, keys.alive_key("demo", "motion"), present=True, timeout_s=30)
        command(sim, MoveTo(pose=pose(0.5, 0.0, 0.25), speed_mps=0.3))
        log.wait_until(lambda s: not s.moving, 20)
        command(sim, MoveTo(pose=pose(0.5, 0.0, 0.65), speed_mps=0.05))  # 8 s away
        log.wait_until(lambda s: s.moving and position(s)[2] > 0.27, 10)
        os.kill(proc.pid, signal.SIGKILL)
        stopped = log.wait_until(lambda s: not s.moving, 5)
        assert position(stopped)[2] < 0.45  # far from the target: it stopped on the loss, not on arrival
        assert stopped.mode == "idle"
    finally:
        log.close()
        proc.kill()
        proc.wait()


def test_reset_is_seeded_and_ground_truth_has_masks(sim):
    reset = lambda seed: call(sim, keys.SIM_RESET.key("demo"), SimReset(seed=seed, objects=["mug", "box_long"]), SimScene, 30)
    truth = lambda: call(sim, keys.SIM_GROUND_TRUTH.key("demo"), GroundTruthRequest(with_mask=True), GroundTruth, 30)
    scene = reset(5)
    assert [o.name for o in scene.objects] == ["mug", "box_long"] and scene.at_rest
    first = truth()
    reset(6)
    other = truth()
    reset(5)
    again = truth()
    a, b, c = ([o.T_base_obj.position_m for o in t.objects] for t in (first, other, again))
    assert np.allclose(a, c, atol=1e-6) and not np.allclose(a, b, atol=1e-3)
    assert first.instance_ids.shape == (480, 640) and first.T_base_cam is not None
    with pytest.raises(RemoteError) as err:
        call(sim, keys.SIM_RESET.key("demo"), SimReset(seed=1, objects=["unicorn"]), SimScene, 30)
    assert err.value.code == ErrorCode.NOT_FOUND


def test_ground_truth_measures_the_card_motion_since_an_earlier_reply(sim):
    # The sec. 8.3.1 measure is the simulator's: a client hands back an earlier reply and reads the motion.
    reset = lambda seed: call(sim, keys.SIM_RESET.key("demo"), SimReset(seed=seed, objects=["mug", "box_long"]), SimScene, 30)
    truth = lambda since=None: call(sim, keys.SIM_GROUND_TRUTH.key("demo"), GroundTruthRequest(motion_since=since),
                                    GroundTruth, 30)
    reset(5)
    before = truth()
    assert all(o.motion is None for o in before.objects)
    still = truth(before.objects)
    assert all(o.motion.translation_m < 1e-4 and o.motion.rotation_rad < 1e-3 and o.motion.tilt_m < 1e-4
               for o in still.objects)
    reset(6)                                  # the same objects elsewhere: as if the gripper had pushed them
    moved = truth(before.objects[:1])
    mug, box = moved.objects
    assert mug.motion is not None and box.motion is None          # the box was not in the earlier reply
    centre = lambda o: o.card_corners_base.mean(0)[:2]
    assert mug.motion.translation_m == pytest.approx(np.linalg.norm(centre(mug) - centre(before.objects[0])))

"""The robot driver adapter: the arm as the motion service sees it, over the driver keys.

The driver is the simulated world or a real arm; both answer ``arm/command`` and publish
``arm/state`` (``schemas/driver.py``). :class:`ArmClient` sends typed commands and waits on the
state stream for them to finish. Safety, as the motion service enforces it:

* every wait has a timeout, and a stop request (``stop_event``) cuts it short; both brake the arm;
* a state stream that goes quiet for ``STATE_SILENCE_S`` means the driver or the link is gone:
  the wait raises :class:`~schemas.errors.Unavailable` after sending a stop;
* poses are checked against the motion service's own workspace before they are sent (the driver
  checks again).
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np
import zenoh

from schemas import codec, keys
from schemas.driver import ArmCommand, ArmCommandReply, ArmState, GripperCommand, MoveTo, Stop, Velocity
from schemas.errors import CallTimeout, HitlError, Stopped, Unavailable, Unsafe
from schemas.geometry import FRAME_BASE, FRAME_GRIPPER, Pose
from services.common.client import call

#: No arm state for this long while waiting on the arm: the driver or the link is gone (s).
STATE_SILENCE_S = 0.5
#: A pose counts as reached within this distance (m) and angle (rad).
REACHED_TOLERANCE_M = 0.003
REACHED_TOLERANCE_RAD = np.radians(2.0)
#: Timeout of one command query (s).
COMMAND_TIMEOUT_S = 2.0


@dataclass(frozen=True)
class Workspace:
    """Where the motion service sends the gripper (base frame B, m): a box in front of the arm.
    [choice] the simulated world's limits (services/sim/world.py MotionLimits); a real arm sets its own."""

    lo_m: tuple[float, float, float] = (0.1, -0.55, 0.0)
    hi_m: tuple[float, float, float] = (0.9, 0.55, 0.7)

    def check(self, T_base_gripper: np.ndarray) -> None:
        p = np.asarray(T_base_gripper)[:3, 3]
        if not np.isfinite(T_base_gripper).all():
            raise Unsafe("the pose is not finite")
        if np.any(p < self.lo_m) or np.any(p > self.hi_m):
            raise Unsafe(f"position {np.round(p, 3).tolist()} is outside the workspace {self.lo_m}..{self.hi_m}",
                         position_m=p.tolist())


def angle_between(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """The rotation angle (rad) taking R_a to R_b."""
    cos = (np.trace(R_a.T @ R_b) - 1) / 2
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


class ArmClient:
    """Commands to the arm and waits on its state, honouring a stop event."""

    def __init__(self, session: zenoh.Session, robot: str, workspace: Workspace = Workspace()) -> None:
        self.session = session
        self.robot = robot
        self.workspace = workspace
        self._key = keys.ARM_COMMAND.key(robot)
        self._state: ArmState | None = None
        self._state_at = time.monotonic()  # the silence before the first state counts from here
        self._changed = threading.Condition()
        self._subscriber = session.declare_subscriber(keys.ARM_STATE.key(robot), self._on_state)

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            state = codec.decode(sample.payload.to_bytes(), ArmState)
        except HitlError:
            return  # a malformed state is not a state; silence is handled by the waits
        with self._changed:
            self._state, self._state_at = state, time.monotonic()
            self._changed.notify_all()

    def close(self) -> None:
        self._subscriber.undeclare()

    # -- commands ---------------------------------------------------------------------------
    def send(self, command) -> ArmState:
        return call(self.session, self._key, ArmCommand(command=command), ArmCommandReply, COMMAND_TIMEOUT_S).state

    def stop(self) -> None:
        """Brake now. Best effort: a driver that cannot be reached stops on its own watchdogs."""
        try:
            self.send(Stop())
        except HitlError:
            pass

    def state(self, timeout_s: float = 2.0) -> ArmState:
        """The latest state, waiting for the first one if none came yet."""
        with self._changed:
            if not self._changed.wait_for(lambda: self._state is not None, timeout_s):
                raise Unavailable("no arm state: is the arm driver running?", key=keys.ARM_STATE.key(self.robot))
            return self._state

    def move_to(self, T_base_gripper: np.ndarray, speed_mps: float, timeout_s: float, stop: threading.Event) -> ArmState:
        """Move in a straight line and wait until the pose is reached and the arm is still."""
        self.workspace.check(T_base_gripper)
        self.send(MoveTo(pose=Pose.from_matrix(T_base_gripper, FRAME_BASE, FRAME_GRIPPER), speed_mps=speed_mps))
        target = np.asarray(T_base_gripper)

        def reached(s: ArmState) -> bool:
            T = s.T_base_gripper.matrix()
            return (not s.moving and np.linalg.norm(T[:3, 3] - target[:3, 3]) < REACHED_TOLERANCE_M
                    and angle_between(T[:3, :3], target[:3, :3]) < REACHED_TOLERANCE_RAD)

        state = self.wait_until(reached, timeout_s, stop, what="reach the pose", give_up=lambda s: s.protective_stop)
        return state

    def gripper(self, action: str, timeout_s: float, stop: threading.Event, width_m: float | None = None,
                force_n: float | None = None) -> ArmState:
        """Open, close or go to a width, and wait until the fingers have stopped."""
        self.send(GripperCommand(action=action, width_m=width_m, force_n=force_n))
        time.sleep(0.05)  # let the fingers start before "not moving" can mean "done"
        return self.wait_until(lambda s: not s.gripper_moving, timeout_s, stop, what=f"{action} the gripper")

    def send_gripper(self, action: str) -> ArmState:
        """Open or close without waiting (the assisted control keeps its loop running)."""
        return self.send(GripperCommand(action=action))

    def velocity(self, twist_base: tuple[float, ...], deadman_s: float) -> ArmState:
        return self.send(Velocity(twist_base=twist_base, deadman_s=deadman_s))

    def wait_until(self, predicate: Callable[[ArmState], bool], timeout_s: float, stop: threading.Event, *,
                   what: str, give_up: Callable[[ArmState], bool] = lambda s: False) -> ArmState:
        """Wait for a state satisfying ``predicate``. Stops the arm and raises on a stop request,
        a timeout, a silent state stream, or a state for which ``give_up`` holds."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                state, age = self._state, time.monotonic() - self._state_at
                if state is not None and age < STATE_SILENCE_S and predicate(state):
                    return state
                problem = None
                if stop.is_set():
                    problem = Stopped(f"stopped before the arm could {what}")
                elif age >= STATE_SILENCE_S:
                    problem = Unavailable(f"the arm state stream went quiet while waiting to {what}",
                                          silence_s=round(age, 3))
                elif state is not None and give_up(state):
                    problem = Unsafe(f"the arm hit something on its way to {what} and stopped")
                elif time.monotonic() > deadline:
                    problem = CallTimeout(f"the arm did not {what} within {timeout_s:g} s")
                if problem is not None:
                    break
                self._changed.wait(0.05)
        self.stop()
        raise problem

"""The robot driver adapter: the arm as the motion service sees it, over the driver keys.

The driver is the simulated world or a real arm; both answer ``arm/command`` and publish
``arm/state`` (``schemas/driver.py``). :class:`ArmClient` sends typed commands and waits on the
state stream for them to finish; it is an :class:`~services.core.execution.ArmDriver`. Safety, as
the motion service enforces it:

* every wait has a timeout, and a stop request (``stop_event``) cuts it short; both brake the arm;
* a state stream that goes quiet for ``state_silence_s`` means the driver or the link is gone:
  the wait raises :class:`~schemas.errors.Unavailable` ("the arm's state stopped arriving", cause
  ``arm_state_silent``) after sending a stop;
* the stream must be one arm's: stamps increasing, no move faster than the arm can make
  (:func:`~services.core.arm.state_discontinuity`). A discontinuity during an operation (a second
  publisher, a forged or replayed sample, a driver restarted under us) stops the arm and raises
  :class:`~schemas.errors.Unsafe` (cause ``arm_state_discontinuous``) from the operation's next wait.
  One between operations (a simulated world reset to a new scene restarts its clock) is logged and
  forgiven when the next operation begins (:meth:`ArmClient.begin_operation`);
* poses are checked against the arm description (``services/core/arm.py``) before they are sent
  (the driver checks again).
"""
from __future__ import annotations

import logging
import threading
import time
from typing import Callable

import numpy as np
import zenoh

from schemas import codec, keys
from schemas.driver import ArmCommand, ArmCommandReply, ArmState, GripperCommand, MoveTo, Stop, Velocity
from schemas.errors import CallTimeout, HitlError, Stopped, Unavailable, Unsafe
from schemas.geometry import FRAME_BASE, FRAME_GRIPPER, Pose
from services.common.client import call
from services.core.arm import ArmDescription, at_pose, pose_problem, state_discontinuity

log = logging.getLogger("hitl.motion")

#: No arm state for this long while waiting on the arm: the driver or the link is gone (s); the
#: default of the motion service's ``state_silence_s`` setting. [choice] 1 s: about 3 times the
#: largest gap measured with both cores busy (bench/load.py), so load alone does not stop a pick,
#: and the arm is braked by then; a dead driver is noticed sooner by its liveliness token, so this
#: limit catches a hung driver or a link that fails without closing.
STATE_SILENCE_S = 1.0
#: Timeout of one command query (s).
COMMAND_TIMEOUT_S = 2.0


class ArmClient:
    """Commands to the arm and waits on its state, honouring a stop event."""

    def __init__(self, session: zenoh.Session, robot: str, arm: ArmDescription = ArmDescription(),
                 state_silence_s: float = STATE_SILENCE_S) -> None:
        if not state_silence_s > 0:
            raise ValueError(f"state_silence_s must be > 0, got {state_silence_s!r}")
        self.session = session
        self.robot = robot
        self.arm = arm
        self.state_silence_s = state_silence_s
        self._key = keys.ARM_COMMAND.key(robot)
        self._state: ArmState | None = None
        self._state_at = time.monotonic()  # the silence before the first state counts from here
        self._discontinuity: dict | None = None  # the first break in the stream since the operation began
        self._baseline_s = -1.0   # the stamp the operation began from (begin_operation)
        self._changed = threading.Condition()
        self._subscriber = session.declare_subscriber(keys.ARM_STATE.key(robot), self._on_state)

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            state = codec.decode(sample.payload.to_bytes(), ArmState)
        except HitlError:
            return  # a malformed state is not a state; silence is handled by the waits
        with self._changed:
            previous = self._state
            if previous is not None and state.stamp_s <= self._baseline_s:
                return  # older than the operation's start: not news, and not believed
            problem = None if previous is None else state_discontinuity(previous, state, self.arm, self.state_silence_s)
            if problem is not None and self._discontinuity is None:
                self._discontinuity = {"reason": problem, "previous_stamp_s": previous.stamp_s, "stamp_s": state.stamp_s}
                log.warning("arm state stream discontinuous: %s", problem)
            self._state, self._state_at = state, time.monotonic()
            self._changed.notify_all()

    def begin_operation(self) -> None:
        """An operation that moves the arm begins: the arm is braked (it belongs to nobody until
        now) and the stop's reply is the state the stream must continue from. A break in the stream
        before now is forgiven (a simulated world reset to a new scene puts the arm home), samples
        older than that reply are ignored (on their way before the operation began), and every
        break from now on ends the operation. Raises when the arm cannot be reached."""
        state = self.send(Stop())
        with self._changed:
            self._discontinuity = None
            # The reply is the baseline even when older samples came later than it, or when a
            # restarted driver's clock began again from zero.
            self._baseline_s = state.stamp_s
            self._state, self._state_at = state, time.monotonic()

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

    def check_pose(self, T_base_gripper: np.ndarray) -> None:
        """Unsafe unless the arm description lets the gripper go to this pose."""
        problem = pose_problem(self.arm, T_base_gripper)   # the driver's own check, before anything moves
        if problem is not None:
            T = np.asarray(T_base_gripper, dtype=float)
            raise Unsafe(problem, position_m=T[:3, 3].tolist() if T.shape == (4, 4) else None)

    def move_to(self, T_base_gripper: np.ndarray, speed_mps: float, timeout_s: float, stop: threading.Event) -> ArmState:
        """Move in a straight line and wait until the pose is reached and the arm is still."""
        self.check_pose(T_base_gripper)
        self.send(MoveTo(pose=Pose.from_matrix(T_base_gripper, FRAME_BASE, FRAME_GRIPPER), speed_mps=speed_mps))
        return self.wait_until(lambda s: at_pose(s, T_base_gripper, self.arm), timeout_s, stop, what="reach the pose",
                               give_up=lambda s: s.protective_stop)

    def gripper(self, action: str, timeout_s: float, stop: threading.Event, width_m: float | None = None,
                force_n: float | None = None) -> ArmState:
        """Open, close or go to a width, and wait until the fingers have stopped."""
        self.send(GripperCommand(action=action, width_m=width_m, force_n=force_n))
        time.sleep(0.05)  # let the fingers start before "not moving" can mean "done"
        return self.wait_until(lambda s: not s.gripper_moving, timeout_s, stop, what=f"{action} the gripper")

    def hold(self, seconds: float, stop: threading.Event) -> ArmState:
        """Keep still for ``seconds``, watching the state stream (silence or a stop ends it)."""
        end = time.monotonic() + seconds
        return self.wait_until(lambda s: time.monotonic() >= end, seconds + 1.0, stop, what="hold still")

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
                if state is not None and age < self.state_silence_s and self._discontinuity is None and predicate(state):
                    return state
                problem = None
                if stop.is_set():
                    problem = Stopped(f"stopped before the arm could {what}")
                elif age >= self.state_silence_s:
                    problem = Unavailable(f"the arm's state stopped arriving (none for {age:.2f} s, the limit is "
                                          f"{self.state_silence_s:g} s) while waiting to {what}: the arm driver or "
                                          f"its link is down; the arm was told to stop", cause="arm_state_silent",
                                          silence_s=round(age, 3), limit_s=self.state_silence_s)
                elif self._discontinuity is not None:
                    problem = Unsafe(f"the arm state stream is not one arm's while waiting to {what}: "
                                     f"{self._discontinuity['reason']}; the arm was told to stop",
                                     cause="arm_state_discontinuous", **self._discontinuity)
                elif state is not None and give_up(state):
                    problem = Unsafe(f"the arm hit something on its way to {what} and stopped")
                elif time.monotonic() > deadline:
                    problem = CallTimeout(f"the arm did not {what} within {timeout_s:g} s")
                if problem is not None:
                    break
                self._changed.wait(0.05)
        self.stop()
        raise problem

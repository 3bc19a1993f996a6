"""The assisted velocity control on the arm: three inputs from ``motion/teleop`` to velocity commands.

A control loop at ``AssistParams.control_hz`` steps :class:`~services.motion.assisted.AssistedController` with
the latest inputs and the measured gripper pose, and sends its twist as a velocity command with a
short deadman. Safety: inputs older than ``input_timeout_s`` count as released (a lost operator
link stops the arm); the deadman stops the arm when this service dies or hangs; ``motion/stop``
ends the session.
"""
from __future__ import annotations

import logging
import threading
import time

from schemas.errors import HitlError
from schemas.motion import AssistState, TeleopInput
from services.core.gripper import GRIPPER
from services.motion.arm import ArmClient
from services.motion.assisted import DEFAULT_ASSIST, AssistedController, AssistParams, Command, PregraspTarget

#: The gripper counts as open above this commanded width (m).
OPEN_WIDTH_M = GRIPPER.stroke_m - 0.005
#: The state is published at least this often (s), and at once on a mode change.
STATE_PERIOD_S = 0.2

log = logging.getLogger("hitl.motion")


def state_message(cmd: Command | None, controller: AssistedController, active: bool) -> AssistState:
    switch = cmd.switches[-1].reason if cmd and cmd.switches else ""
    sphere = cmd.sphere if cmd else None
    target = controller.target
    return AssistState(active=active, mode=str(controller.mode), note=cmd.note if cmd else "", last_switch=switch,
                       approach=target.approach if target is not None else None,
                       sphere_phi_theta_r=(sphere.phi_rad, sphere.theta_rad, sphere.r_m) if sphere else None)


class AssistSession:
    """One run of the assisted velocity control, from a selected point until stopped."""

    def __init__(self, arm: ArmClient, target: PregraspTarget, stop: threading.Event, publish,
                 params: AssistParams = DEFAULT_ASSIST) -> None:
        self.arm = arm
        self.stop = stop
        self.publish = publish
        self.params = params
        self.controller = AssistedController(params=params)
        self.controller.select(target)
        self._inputs = (0, 0, 0)
        self._inputs_at = 0.0
        self._lock = threading.Lock()

    def on_input(self, message: TeleopInput) -> None:
        with self._lock:
            self._inputs, self._inputs_at = (message.c1, message.c2, message.c3), time.monotonic()

    def inputs(self) -> tuple[int, int, int]:
        with self._lock:
            fresh = time.monotonic() - self._inputs_at < self.params.input_timeout_s
            return self._inputs if fresh else (0, 0, 0)

    def run(self) -> None:
        """The control loop; returns when ``stop`` is set or the arm fails."""
        period = 1.0 / self.params.control_hz
        last_mode, last_published = None, 0.0
        cmd = None
        try:
            while not self.stop.wait(period):
                state = self.arm.state()
                cmd = self.controller.step(time.monotonic(), self.inputs(), state.T_base_gripper.matrix(),
                                           state.gripper_width_cmd_m >= OPEN_WIDTH_M)
                if cmd.gripper is not None:
                    self.arm.send_gripper(cmd.gripper)
                elif any(cmd.twist_base):
                    self.arm.velocity(cmd.twist_base, self.params.velocity_deadman_s)
                elif state.mode == "velocity":
                    self.arm.stop()  # no input: brake now instead of waiting for the deadman
                now = time.monotonic()
                if cmd.mode != last_mode or now - last_published > STATE_PERIOD_S:
                    self.publish(state_message(cmd, self.controller, active=True))
                    last_mode, last_published = cmd.mode, now
        except HitlError as exc:
            log.error("assisted control ended: %s", exc)
        finally:
            self.arm.stop()
            self.publish(state_message(cmd, self.controller, active=False))

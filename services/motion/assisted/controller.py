"""The assisted velocity control as a pure, clocked state machine (dissertation sec. 7.2, Fig. 7.4).

:meth:`AssistedController.step` takes the time, the three inputs and the measured gripper pose and
returns a :class:`Command`: the twist of G in B to send (always within the speed limits), or a
gripper open/close request, the mode, and every switch with its reason. It reads no clock and
does no I/O: the caller's ``t_s`` is the only time there is, so tests replay any timing exactly.

Rules that hold in every mode:
  * no input -> zero twist (the pre-grasp move too runs only while c3 = +1 is held);
  * after any switch, a channel that was pressed at the switch is ignored until it is released,
    so a held key never carries over into the new mode's meaning (holding c3 = -1 to approach must
    not start a roll when r drops below 0.04 m and c3 becomes the roll channel);
  * a refused step (bad input) raises AssistedInputError and changes nothing.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from .checks import AssistedInputError, check_bool, check_inputs, check_pose, check_time
from .params import DEFAULT_ASSIST, GAMMA_RAD, AssistParams
from .pregrasp import PregraspTarget
from .sphere import ObjectFrame, jacobian

GripperRequest = Literal["open", "close"]
Twist = tuple[float, float, float, float, float, float]


class Mode(StrEnum):
    """The four modes of Fig. 7.4."""

    PREGRASP = "pregrasp"
    """Select the object point, then move to the pre-grasp pose 0.1 m away."""
    DIRECTION = "direction"
    """Grasp direction on the virtual sphere: (phi, theta, r) rates of eq. (7.2)."""
    FINETUNE = "finetune"
    """x, y and roll of G in its own frame, eq. (7.19)."""
    FINAL = "final"
    """Depth, back to the previous mode, open/close the gripper."""


NOTES = {
    "select": "Pre-grasp: select the object. c1/c2 move the cursor, c3 + confirms the point.",
    "move": "Pre-grasp: hold c3 + to move to the pre-grasp pose; c3 - cancels the selection.",
    Mode.DIRECTION: "Grasp direction: c1 around the object, c2 up/down over it, c3 - approach / + back off.",
    Mode.FINETUNE: "Finetuning: c1 along x (closing), c2 along y, c3 roll. Release all for 3 s to finish.",
    Mode.FINAL: "Final stage: c1 + close / - open the gripper, c2 back to finetuning, c3 - deeper / + back.",
}
"""The textual note of the current stage that the GUI shows in the low autonomy mode (sec. 7.1)."""

CHANNELS = {
    "select": (("cursor left", "cursor right"), ("cursor up", "cursor down"), ("-", "confirm the point")),
    "move": (("-", "-"), ("-", "-"), ("cancel the selection", "move to the pre-grasp (hold)")),
    Mode.DIRECTION: (("around the object -", "around the object +"), ("up over it", "down over it"),
                     ("approach", "back off")),
    Mode.FINETUNE: (("along x (closing) -", "along x (closing) +"), ("along y -", "along y +"), ("roll -", "roll +")),
    Mode.FINAL: (("open the gripper", "close the gripper"), ("back to finetuning", "back to finetuning"),
                 ("deeper", "back")),
}
"""What input c1, c2 and c3 do at -1 and at +1 in each stage, as :data:`NOTES` says it (for the GUI's
three channels); "-" where a direction does nothing."""


@dataclass(frozen=True)
class Switch:
    """One change of mode (or of the pre-grasp selection), when and why."""

    t_s: float
    from_mode: Mode
    to_mode: Mode
    reason: str


@dataclass(frozen=True)
class SphereCoordinates:
    """Where G is on the virtual sphere: (phi, theta, r) of its origin in {O} (eq. 7.3)."""

    phi_rad: float
    theta_rad: float
    r_m: float


@dataclass(frozen=True)
class Command:
    """What one :meth:`AssistedController.step` asks of the arm, and what the GUI shows."""

    t_s: float
    mode: Mode
    twist_base: Twist
    """(vx, vy, vz, wx, wy, wz) of the gripper frame G in B, m/s and rad/s, within the speed limits.
    All zero when nothing is to move (send it too: it stops the arm before the deadman does)."""
    gripper: GripperRequest | None
    """A gripper request (final stage only); the twist is zero when there is one."""
    switches: tuple[Switch, ...]
    """The switches since the previous command, oldest first (usually none)."""
    limited: bool
    """The twist was scaled down to the speed limits."""
    cursor_px: tuple[float, float]
    """(u, v) of the selection cursor (pre-grasp mode, before a point is selected)."""
    select_px: tuple[float, float] | None
    """Set on the step where the user confirmed the cursor (c3 +): de-project this pixel with
    :func:`pregrasp.pregrasp_target` and pass the result to :meth:`AssistedController.select`."""
    sphere: SphereCoordinates | None
    """G on the virtual sphere, once a point is selected."""
    note: str
    """The textual note of the current stage for the GUI (:data:`NOTES`)."""


def bound_twist(twist: np.ndarray, max_linear_mps: float, max_angular_radps: float) -> tuple[np.ndarray, bool]:
    """Scale the whole twist by one factor so that |v| and |w| are within the limits; the direction
    of the motion (e.g. the rotation about the object point) is kept. Returns (twist, was_scaled)."""
    v, w = np.linalg.norm(twist[:3]), np.linalg.norm(twist[3:])
    scale = min(1.0, max_linear_mps / v if v > 0 else 1.0, max_angular_radps / w if w > 0 else 1.0)
    return twist * scale, scale < 1.0


class AssistedController:
    """The assisted velocity control of sec. 7.2.

    Typical use, one step per input sample and arm state (e.g. 50 to 100 Hz)::

        ctl = AssistedController()
        cmd = ctl.step(t_s, (c1, c2, c3), T_base_gripper, gripper_open)
        if cmd.select_px:                      # the user confirmed a pixel
            ctl.select(pregrasp_target(*cmd.select_px, depth_m, K_px, T_base_cam))
        send(cmd.gripper or cmd.twist_base)

    A GUI that selects with a click or a touch calls :meth:`select` directly.
    """

    def __init__(self, *, image_size_px: tuple[int, int] = (640, 480), gamma_rad: float = GAMMA_RAD,
                 params: AssistParams = DEFAULT_ASSIST) -> None:
        width, height = image_size_px
        if not (width >= 1 and height >= 1):
            raise AssistedInputError("image_size_px", repr(image_size_px), "must be (width, height), both >= 1")
        self.params = params
        self._image_max_px = np.array([width - 1, height - 1], dtype=float)
        self._gamma_rad = float(gamma_rad)
        self._mode = Mode.PREGRASP
        self._target: PregraspTarget | None = None
        self._frame: ObjectFrame | None = None
        self._cursor_px = self._image_max_px / 2
        self._t_s: float | None = None            # time of the last step
        self._entered_s: float | None = None      # when the current mode began (None: at the next step)
        self._last_input_s = -math.inf            # last step with any input pressed
        self._raw = np.zeros(3, dtype=int)        # inputs of the last step
        self._latched = np.zeros(3, dtype=bool)   # channels ignored until released
        self._pending: list[tuple[Mode, Mode, str]] = []

    # --- state --------------------------------------------------------------------------------
    @property
    def mode(self) -> Mode:
        return self._mode

    @property
    def target(self) -> PregraspTarget | None:
        return self._target

    @property
    def object_frame(self) -> ObjectFrame | None:
        """{O} of the virtual sphere (eqs 7.6, 7.7), once a point is selected."""
        return self._frame

    def select(self, target: PregraspTarget) -> None:
        """A point was selected: go (back) to the pre-grasp mode, moving to ``target``."""
        if not isinstance(target, PregraspTarget):
            raise TypeError(f"target must be a PregraspTarget, got {type(target).__name__}")
        frame = ObjectFrame.at(target.point_base_m, self._gamma_rad)
        check_pose(target.T_base_pregrasp, "target.T_base_pregrasp")
        self._target, self._frame = target, frame
        p = target.point_base_m
        self._switch(Mode.PREGRASP, f"point selected at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m: "
                                    f"{target.approach} pre-grasp")

    def reset(self) -> None:
        """Forget the selection: pre-grasp mode, waiting for a point."""
        self._target = self._frame = None
        self._switch(Mode.PREGRASP, "reset: select a point")

    # --- one step -----------------------------------------------------------------------------
    def step(self, t_s: float, inputs: tuple[int, int, int], T_base_gripper: np.ndarray,
             gripper_open: bool) -> Command:
        """Advance to time ``t_s`` (seconds, never backwards) with the inputs (c1, c2, c3), each -1, 0
        or 1, the measured pose of G in B (4x4) and whether the gripper is open."""
        t = check_time(t_s, self._t_s)
        raw = np.array(check_inputs(inputs))
        T = check_pose(T_base_gripper, "T_base_gripper")
        is_open = check_bool(gripper_open, "gripper_open")
        # Every input is valid: from here on the state changes.
        dt = 0.0 if self._t_s is None else min(t - self._t_s, self.params.cursor_max_step_s)
        self._t_s = t
        if self._entered_s is None:
            self._entered_s = t
        self._raw = raw
        self._latched &= raw != 0
        if raw.any():
            self._last_input_s = t
        sphere = None
        if self._frame is not None:
            phi, theta, r = self._frame.coordinates(T[:3, 3])
            sphere = SphereCoordinates(float(phi), float(theta), float(r))

        self._automatic_switch(t, raw, T, sphere)
        c = np.where(self._latched, 0, raw)
        twist, gripper, select_px = self._act(c, T, is_open, dt, sphere)
        twist, limited = bound_twist(twist, self.params.max_linear_speed_mps, self.params.max_angular_speed_radps)

        switches = tuple(Switch(t, a, b, why) for a, b, why in self._pending)
        self._pending.clear()
        note = NOTES[self._mode if self._mode is not Mode.PREGRASP else ("move" if self._target else "select")]
        return Command(t_s=t, mode=self._mode, twist_base=tuple(float(x) for x in twist), gripper=gripper,
                       switches=switches, limited=limited,
                       cursor_px=(float(self._cursor_px[0]), float(self._cursor_px[1])), select_px=select_px,
                       sphere=sphere if self._frame is not None else None, note=note)

    # --- internals ----------------------------------------------------------------------------
    def _switch(self, to: Mode, reason: str) -> None:
        """Enter ``to``; every channel pressed now is ignored until released."""
        self._pending.append((self._mode, to, reason))
        self._mode = to
        self._entered_s = self._t_s
        self._latched |= self._raw != 0

    def _automatic_switch(self, t: float, raw: np.ndarray, T: np.ndarray, sphere: SphereCoordinates | None) -> None:
        """The switches of Fig. 7.4, checked before the step acts."""
        p = self.params
        if self._mode is Mode.PREGRASP and self._target is not None:
            dp_m, drot_rad = self._pregrasp_error(T)
            if np.linalg.norm(dp_m) < p.pregrasp_position_tol_m and np.linalg.norm(drot_rad) < p.pregrasp_angle_tol_rad:
                self._switch(Mode.DIRECTION, f"reached the pre-grasp pose ({1e3 * np.linalg.norm(dp_m):.1f} mm, "
                                             f"{math.degrees(np.linalg.norm(drot_rad)):.1f} deg off)")
        elif self._mode is Mode.DIRECTION and sphere.r_m < p.finetune_radius_m:
            self._switch(Mode.FINETUNE, f"r = {sphere.r_m:.4f} m < {p.finetune_radius_m} m")
        elif self._mode is Mode.FINETUNE and t - max(self._last_input_s, self._entered_s) >= p.final_idle_s:
            self._switch(Mode.FINAL, f"no input for {p.final_idle_s:g} s")
        elif self._mode is Mode.FINAL and raw[1] != 0 and not self._latched[1]:
            # "the second input channel to return to the previous control mode": final is entered
            # only from finetuning, so that is the previous mode.
            self._switch(Mode.FINETUNE, "c2: back to the finetuning mode")

    def _pregrasp_error(self, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(position error in B, rotation error as a rotation vector in B) to the pre-grasp pose."""
        T_goal = self._target.T_base_pregrasp
        return (T_goal[:3, 3] - T[:3, 3],
                Rotation.from_matrix(T_goal[:3, :3] @ T[:3, :3].T).as_rotvec())

    def _act(self, c: np.ndarray, T: np.ndarray, is_open: bool, dt: float,
             sphere: SphereCoordinates | None) -> tuple[np.ndarray, GripperRequest | None, tuple[float, float] | None]:
        """The mode's answer to the (unlatched) inputs c: (twist, gripper request, selected pixel)."""
        p = self.params
        twist = np.zeros(6)
        R_base_gripper = T[:3, :3]
        if self._mode is Mode.PREGRASP:
            if self._target is None:
                self._cursor_px = np.clip(self._cursor_px + c[:2] * p.cursor_rate_px_s * dt, 0.0, self._image_max_px)
                if c[2] == 1:
                    self._latched[2] = True  # one confirmation per press
                    return twist, None, (float(self._cursor_px[0]), float(self._cursor_px[1]))
            elif c[2] == 1:  # hold to run
                dp_m, drot_rad = self._pregrasp_error(T)
                twist = p.pregrasp_gain_per_s * np.concatenate([dp_m, drot_rad])
            elif c[2] == -1:
                self._target = self._frame = None
                self._switch(Mode.PREGRASP, "c3 -: selection cancelled")
        elif self._mode is Mode.DIRECTION and c.any():
            # eq. (7.2): (phi', theta', r') from the inputs; eq. (7.18): the twist through J
            rates = c * np.array([p.direction_phi_rate_radps, p.direction_theta_rate_radps, p.direction_r_rate_mps])
            twist = jacobian(self._frame, sphere.phi_rad, sphere.theta_rad, sphere.r_m) @ rates
        elif self._mode is Mode.FINETUNE:  # eq. (7.19): x, y and roll in G, sent in B
            twist[:3] = R_base_gripper @ [c[0] * p.finetune_x_rate_mps, c[1] * p.finetune_y_rate_mps, 0.0]
            twist[3:] = R_base_gripper @ [0.0, 0.0, c[2] * p.finetune_roll_rate_radps]
        elif self._mode is Mode.FINAL:
            if c[0] != 0:
                request: GripperRequest = "close" if c[0] == 1 else "open"
                # Only a request that changes the gripper: a held key does not repeat it.
                return twist, (request if (request == "close") == is_open else None), None
            twist[:3] = R_base_gripper @ [0.0, 0.0, -c[2] * p.final_depth_rate_mps]  # c3 - deeper, as r' in eq. (7.2)
        return twist, None, None
